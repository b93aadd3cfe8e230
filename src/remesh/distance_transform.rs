//! Exact anisotropic Euclidean distance transform of a binary mask.
//!
//! Method: P. F. Felzenszwalb and D. P. Huttenlocher, "Distance Transforms of Sampled
//! Functions", Theory of Computing 8(19), pp. 415–428, 2012. The squared distance is
//! separable: one pass per axis computes the lower envelope of the parabolas
//! `(x − x_q)² + f(q)` along each grid line (x_q = q · spacing of that axis), in linear
//! time per line.
//!
//! Contract:
//! - Input: a binary mask (`Volume<u8>`, non-zero = object). Output: for every voxel,
//!   the Euclidean distance in millimetres from its centre to the nearest voxel centre of
//!   the background (mask value 0) *inside the grid*; background voxels get 0. When the
//!   grid holds no background at all, every value is `f64::INFINITY`.
//! - Spacing is the grid's per-axis spacing (mm); the direction matrix is orthonormal,
//!   so it does not change distances. The result is exact up to f64 rounding of sums of
//!   squares (tested against brute force to 1e-9 mm).
//! - Output grid = input grid.

use crate::volume::Volume;

/// Squared distance (mm²) from each voxel centre to the nearest background voxel centre,
/// flat in Fortran order (`i` fastest). See the module docs.
pub fn squared_distance_to_background(mask: &Volume<u8>) -> Vec<f64> {
    let [nx, ny, nz] = mask.dims();
    let m = mask.as_fortran_slice();
    let mut d: Vec<f64> = m
        .iter()
        .map(|&v| if v == 0 { 0.0 } else { f64::INFINITY })
        .collect();
    let sp = mask.grid.spacing;
    let n_max = nx.max(ny).max(nz);
    let mut scratch = Scratch::new(n_max);
    // Axis i (stride 1), j (stride nx), k (stride nx·ny).
    let axes = [
        (nx, 1usize, sp[0], ny * nz),
        (ny, nx, sp[1], nx * nz),
        (nz, nx * ny, sp[2], nx * ny),
    ];
    for (axis, &(n, stride, h, lines)) in axes.iter().enumerate() {
        if n == 0 {
            continue;
        }
        for l in 0..lines {
            let start = match axis {
                0 => l * nx,
                1 => (l % nx) + (l / nx) * nx * ny,
                _ => l,
            };
            for q in 0..n {
                scratch.f[q] = d[start + q * stride];
            }
            scratch.envelope(n, h);
            for q in 0..n {
                d[start + q * stride] = scratch.out[q];
            }
        }
    }
    d
}

/// Distance (mm) to the nearest background voxel centre, as a volume on the mask's grid.
pub fn distance_to_background(mask: &Volume<u8>) -> Volume<f64> {
    let d = squared_distance_to_background(mask)
        .into_iter()
        .map(f64::sqrt)
        .collect();
    Volume::from_fortran_vec(mask.grid, d)
}

/// Buffers of the 1D lower-envelope pass.
struct Scratch {
    f: Vec<f64>,
    out: Vec<f64>,
    /// Sites (indices) of the parabolas on the envelope.
    v: Vec<usize>,
    /// Boundaries between envelope parabolas (z[k] .. z[k+1] belongs to v[k]).
    z: Vec<f64>,
}

impl Scratch {
    fn new(n: usize) -> Self {
        Scratch {
            f: vec![0.0; n],
            out: vec![0.0; n],
            v: vec![0; n],
            z: vec![0.0; n + 1],
        }
    }

    /// Lower envelope of `(x − q·h)² + f[q]` over the finite `f[q]`, sampled at x = p·h.
    fn envelope(&mut self, n: usize, h: f64) {
        let f = &self.f;
        let mut k: isize = -1;
        for q in 0..n {
            if !f[q].is_finite() {
                continue;
            }
            let xq = q as f64 * h;
            loop {
                if k < 0 {
                    k = 0;
                    self.v[0] = q;
                    self.z[0] = f64::NEG_INFINITY;
                    self.z[1] = f64::INFINITY;
                    break;
                }
                let vk = self.v[k as usize];
                let xv = vk as f64 * h;
                // Abscissa where parabola q overtakes parabola v[k].
                let s = ((f[q] + xq * xq) - (f[vk] + xv * xv)) / (2.0 * (xq - xv));
                if s <= self.z[k as usize] {
                    k -= 1;
                    continue;
                }
                k += 1;
                self.v[k as usize] = q;
                self.z[k as usize] = s;
                self.z[k as usize + 1] = f64::INFINITY;
                break;
            }
        }
        if k < 0 {
            self.out[..n].fill(f64::INFINITY);
            return;
        }
        let mut j = 0usize;
        for p in 0..n {
            let x = p as f64 * h;
            while self.z[j + 1] < x {
                j += 1;
            }
            let dx = x - self.v[j] as f64 * h;
            self.out[p] = dx * dx + f[self.v[j]];
        }
    }
}
