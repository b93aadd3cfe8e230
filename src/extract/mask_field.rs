//! A smooth scalar field from a binary mask, for extractors that refine on a continuous
//! interpolant ([`crate::extract::precise_marching_cubes`]): a Gaussian pre-filter.
//!
//! # Reference
//! - J. J. Koenderink, "The structure of images", Biol. Cybern. 50, 1984: Gaussian scale
//!   space, here applied to a binary segmentation before isosurfacing.
//!
//! # Contract
//! - Output: the mask's indicator (`mask != 0` → 1, else 0) convolved with a separable
//!   Gaussian of standard deviation `sigma_mm` in world mm along every axis (`σ / spacing`
//!   samples per axis, so anisotropic grids get the same physical blur), truncated at 3σ and
//!   normalised over the full kernel. Samples outside the volume count as 0, so an object
//!   touching the border still closes. On a rectilinear k axis (slices at their measured
//!   positions) the k pass weighs each slice by its thickness times the Gaussian of its
//!   distance in mm (a quadrature of the same continuous filter on the uneven lattice). Values lie in `[0, 1]`; the surface is the `0.5`
//!   level set. `sigma_mm <= 0` returns the indicator unchanged.
//! - Effect on the surface: flat parts stay in place; a convex part of curvature radius `R`
//!   moves inward by about `σ² / (2R)` per principal curvature (for a sphere, `σ² / R`), so
//!   σ should stay well below the radius of the thinnest structure.
//! - Deterministic; parallel over slabs.

use crate::volume::Volume;
use rayon::prelude::*;

/// The normalised Gaussian kernel of `sigma` samples, truncated at 3σ (at least radius 1).
fn kernel(sigma: f64) -> Vec<f32> {
    let r = ((3.0 * sigma).ceil() as usize).max(1);
    let w: Vec<f64> = (0..=2 * r)
        .map(|i| {
            let x = i as f64 - r as f64;
            (-0.5 * x * x / (sigma * sigma)).exp()
        })
        .collect();
    let s: f64 = w.iter().sum();
    w.iter().map(|x| (x / s) as f32).collect()
}

/// Output block `x` of one axis of a separable filter: `o = Σ_t w[t] · src[x + t - r]`
/// over blocks of `block` values (the other axes inside a block), zero outside the
/// `src.len() / block` blocks. Sequential; the callers parallelise over lines or slabs.
fn convolve_block(src: &[f32], block: usize, x: usize, w: &[f32], o: &mut [f32]) {
    let n = src.len() / block;
    let r = w.len() / 2;
    o.fill(0.0);
    for (t, &wt) in w.iter().enumerate() {
        let y = x as isize + t as isize - r as isize;
        if y < 0 || y as usize >= n {
            continue;
        }
        let s = &src[y as usize * block..(y as usize + 1) * block];
        for (a, &b) in o.iter_mut().zip(s) {
            *a += wt * b;
        }
    }
}

/// The Gaussian-filtered indicator of `mask` (see the module docs).
pub fn gaussian_mask_field(mask: &Volume<u8>, sigma_mm: f64) -> Volume<f32> {
    let grid = mask.grid;
    let [nx, ny, _] = grid.dims;
    let mut a: Vec<f32> = mask
        .as_fortran_slice()
        .iter()
        .map(|&m| (m != 0) as u8 as f32)
        .collect();
    if sigma_mm.is_nan() || sigma_mm <= 0.0 || a.is_empty() {
        return Volume::from_fortran_vec(grid, a);
    }
    let mut b = vec![0.0f32; a.len()];
    // x: along each row, rows in parallel.
    let wx = kernel(sigma_mm / grid.spacing[0]);
    b.par_chunks_mut(nx)
        .zip(a.par_chunks(nx))
        .for_each(|(o, s)| {
            for (x, ox) in o.chunks_mut(1).enumerate() {
                convolve_block(s, 1, x, &wx, ox);
            }
        });
    // y: rows of nx within each slab, slabs in parallel.
    let wy = kernel(sigma_mm / grid.spacing[1]);
    a.par_chunks_mut(nx * ny)
        .zip(b.par_chunks(nx * ny))
        .for_each(|(o, s)| {
            for (y, oy) in o.chunks_mut(nx).enumerate() {
                convolve_block(s, nx, y, &wy, oy);
            }
        });
    // z: slabs of nx * ny, in parallel.
    match grid.slice_positions {
        None => {
            let wz = kernel(sigma_mm / grid.spacing[2]);
            b.par_chunks_mut(nx * ny)
                .enumerate()
                .for_each(|(z, oz)| convolve_block(&a, nx * ny, z, &wz, oz));
        }
        Some(t) => {
            let along = grid.direction.z_axis.dot(grid.slice_normal()).abs();
            b.par_chunks_mut(nx * ny).enumerate().for_each(|(z, oz)| {
                let w = rectilinear_weights(t.offsets(), z, sigma_mm / along);
                oz.fill(0.0);
                for (m, wm) in w {
                    for (o, &v) in oz.iter_mut().zip(&a[m * nx * ny..(m + 1) * nx * ny]) {
                        *o += wm * v;
                    }
                }
            });
        }
    }
    Volume::from_fortran_vec(grid, b)
}

/// The weights of output slice `z` on a rectilinear k axis (`t`: slice offsets along k,
/// `sigma` in the same unit): each slice `m` within 3σ gets `h_m · G(t_m − t_z)`, `h_m`
/// its thickness (the quadrature weight of a non-uniform lattice), normalised over the
/// lattice continued beyond the ends with the end steps, so that samples outside the
/// volume count as 0 exactly as on a uniform axis (where this is the uniform kernel).
fn rectilinear_weights(t: &[f64], z: usize, sigma: f64) -> Vec<(usize, f32)> {
    let n = t.len();
    let g = |d: f64| (-0.5 * d * d / (sigma * sigma)).exp();
    let reach = (3.0 * sigma).max(1e-12);
    let thick = |m: usize| match m {
        0 => t[1] - t[0],
        _ if m == n - 1 => t[n - 1] - t[n - 2],
        _ => 0.5 * (t[m + 1] - t[m - 1]),
    };
    let mut w = Vec::new();
    let mut total = 0.0;
    for (m, &tm) in t.iter().enumerate() {
        let d = tm - t[z];
        if d.abs() <= reach {
            let x = thick(m) * g(d);
            total += x;
            w.push((m, x));
        }
    }
    // The virtual lattice beyond the ends (value 0, weight in the normaliser).
    for (edge, step, dir) in [
        (t[0], t[1] - t[0], -1.0),
        (t[n - 1], t[n - 1] - t[n - 2], 1.0),
    ] {
        let mut j = 1.0;
        loop {
            let d = edge + dir * j * step - t[z];
            if d.abs() > reach {
                break;
            }
            total += step * g(d);
            j += 1.0;
        }
    }
    w.into_iter()
        .map(|(m, x)| (m, (x / total) as f32))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::Grid;
    use glam::DVec3;

    #[test]
    fn rectilinear_k_pass_is_the_uniform_kernel_on_even_positions_and_keeps_a_plane_edge() {
        // Even offsets through the rectilinear path: the uniform kernel's weights.
        let t: Vec<f64> = (0..12).map(|k| 1.5 * k as f64).collect();
        let w = rectilinear_weights(&t, 6, 2.0);
        let u = kernel(2.0 / 1.5);
        let r = u.len() / 2;
        for (m, x) in &w {
            let want = u[(*m + r) - 6];
            assert!((x - want).abs() < 1e-6, "slice {m}: {x} vs {want}");
        }
        // A mask filling slices with offset < 5 mm on the uneven axis 0,1,2,3,4,6,9,10,11:
        // the 0.5 level stays between the slices at 4 and 6 mm.
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 9.0, 10.0, 11.0];
        let grid = Grid::new([3, 3, 9], [1.0; 3], DVec3::ZERO)
            .with_slice_positions(&t)
            .unwrap();
        let data: Vec<u8> = (0..grid.len()).map(|n| (t[n / 9] < 5.0) as u8).collect();
        let f = gaussian_mask_field(&Volume::from_fortran_vec(grid, data), 1.0);
        let at = |k: usize| f.as_fortran_slice()[k * 9 + 4];
        assert!(at(4) > 0.5 && at(5) < 0.5, "{} {}", at(4), at(5));
        assert!((0..9).all(|k| (0.0..=1.0 + 1e-6).contains(&at(k))));
    }

    #[test]
    fn half_space_edge_stays_at_the_voxel_boundary() {
        // Mask x < 10 in a 20-wide volume: the 0.5 level between samples 9 and 10, for any σ
        // (checked on a row whose y/z kernels stay inside the volume).
        let grid = Grid::new([20, 13, 9], [0.7, 1.0, 2.0], DVec3::ZERO);
        let mut m = Volume::<u8>::zeros(grid);
        let data: Vec<u8> = (0..grid.len()).map(|n| (n % 20 < 10) as u8).collect();
        m = Volume::from_fortran_vec(m.grid, data);
        for sigma in [0.5, 1.0, 2.0] {
            let f = gaussian_mask_field(&m, sigma);
            let s = 20 * (6 + 13 * 4); // j = 6, k = 4
            let row = &f.as_fortran_slice()[s..s + 20];
            assert!(
                (row[9] + row[10] - 1.0).abs() < 1e-5,
                "{sigma}: {:?}",
                &row[8..12]
            );
            assert!(row[9] > 0.5 && row[10] < 0.5);
            assert!(row.iter().all(|&x| (0.0..=1.0 + 1e-6).contains(&x)));
        }
    }
}
