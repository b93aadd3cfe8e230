//! Felzenszwalb–Huttenlocher distance transform against brute force (random masks,
//! anisotropic spacing, 1e-9 mm).

use glam::DVec3;
use medsurf::remesh::distance_transform::{distance_to_background, squared_distance_to_background};
use medsurf::volume::{Grid, Volume};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
}

fn brute(mask: &Volume<u8>) -> Vec<f64> {
    let [nx, ny, nz] = mask.dims();
    let sp = mask.grid.spacing;
    let m = mask.as_fortran_slice();
    let mut bg = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if m[i + nx * (j + ny * k)] == 0 {
                    bg.push([i as f64 * sp[0], j as f64 * sp[1], k as f64 * sp[2]]);
                }
            }
        }
    }
    let mut out = vec![0.0; m.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let p = [i as f64 * sp[0], j as f64 * sp[1], k as f64 * sp[2]];
                out[i + nx * (j + ny * k)] = bg
                    .iter()
                    .map(|b| (p[0] - b[0]).powi(2) + (p[1] - b[1]).powi(2) + (p[2] - b[2]).powi(2))
                    .fold(f64::INFINITY, f64::min);
            }
        }
    }
    out
}

#[test]
fn matches_brute_force_on_random_anisotropic_masks() {
    let mut rng = Lcg(7);
    for trial in 0..60 {
        let dims = [
            1 + (rng.next() % 9) as usize,
            1 + (rng.next() % 9) as usize,
            1 + (rng.next() % 9) as usize,
        ];
        let spacing = [
            0.3 + (rng.next() % 100) as f64 / 40.0,
            0.3 + (rng.next() % 100) as f64 / 40.0,
            0.3 + (rng.next() % 100) as f64 / 40.0,
        ];
        // Object density from sparse to almost full.
        let density = (trial % 6) as u64 * 18 + 5;
        let n = dims[0] * dims[1] * dims[2];
        let vals: Vec<u8> = (0..n).map(|_| (rng.next() % 100 < density) as u8).collect();
        let mask = Volume::from_fortran_vec(Grid::new(dims, spacing, DVec3::ZERO), vals);
        let fast = squared_distance_to_background(&mask);
        let slow = brute(&mask);
        for (a, b) in fast.iter().zip(&slow) {
            if b.is_infinite() {
                assert!(a.is_infinite(), "trial {trial}: {a} vs inf");
            } else {
                assert!(
                    (a.sqrt() - b.sqrt()).abs() <= 1e-9,
                    "trial {trial} dims {dims:?} spacing {spacing:?}: {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn all_object_is_infinite_and_background_is_zero() {
    let g = Grid::new([3, 2, 2], [1.0, 2.0, 0.5], DVec3::ZERO);
    let full = Volume::from_fortran_vec(g, vec![1u8; 12]);
    assert!(distance_to_background(&full)
        .as_fortran_slice()
        .iter()
        .all(|d| d.is_infinite()));
    let empty = Volume::from_fortran_vec(g, vec![0u8; 12]);
    assert!(distance_to_background(&empty)
        .as_fortran_slice()
        .iter()
        .all(|&d| d == 0.0));
}
