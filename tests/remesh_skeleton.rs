//! Lee et al. (1994) thinning: curve skeletons of known shapes have the expected
//! structure, topology is preserved on random blobs, spur pruning keeps true branches,
//! and (when scikit-image is available) the voxel count is comparable to
//! `skimage.morphology.skeletonize` on the same mask.

mod python_support;

use glam::DVec3;
use medsurf::phantom;
use medsurf::remesh::distance_transform::distance_to_background;
use medsurf::remesh::skeleton::{
    degrees, is_simple, nb, octant_euler8, prune_spurs, skeletonize, topology, PruneOptions,
};
use medsurf::volume::{Grid, Volume};

fn mask_from(dims: [usize; 3], spacing: [f64; 3], inside: impl Fn(DVec3) -> bool) -> Volume<u8> {
    let g = Grid::new(dims, spacing, DVec3::ZERO);
    let mut v = Vec::with_capacity(g.len());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                v.push(inside(g.to_world(DVec3::new(i as f64, j as f64, k as f64))) as u8);
            }
        }
    }
    Volume::from_fortran_vec(g, v)
}

fn voxels(v: &Volume<u8>) -> Vec<(DVec3, usize)> {
    let [nx, ny, _] = v.dims();
    v.as_fortran_slice()
        .iter()
        .enumerate()
        .filter(|(_, &x)| x != 0)
        .map(|(n, _)| {
            let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
            (v.grid.to_world(DVec3::new(i as f64, j as f64, k as f64)), n)
        })
        .collect()
}

/// Counts of skeleton voxels with 1 neighbour, and 26-connected clusters of voxels with
/// ≥ 3 neighbours.
fn ends_and_junction_clusters(skel: &Volume<u8>) -> (usize, usize) {
    let deg = degrees(skel);
    let d = deg.as_fortran_slice();
    let ends = d.iter().filter(|&&x| x == 1).count();
    let hub: Vec<u8> = d.iter().map(|&x| (x >= 3) as u8).collect();
    let hubs = topology(&Volume::from_fortran_vec(skel.grid, hub)).components;
    (ends, hubs)
}

#[test]
fn straight_cylinder_gives_one_curve_on_the_axis() {
    let (r, z0, z1) = (3.0, 4.0, 26.0);
    let c = DVec3::new(7.5, 7.5, 0.0);
    let mask = mask_from([31, 31, 61], [0.5, 0.5, 0.5], |p| {
        let q = p - c;
        q.x * q.x + q.y * q.y <= r * r && p.z >= z0 && p.z <= z1
    });
    let mut skel = skeletonize(&mask);
    let t = topology(&skel);
    assert_eq!((t.components, t.tunnels, t.cavities), (1, 0, 0), "{t:?}");
    let raw = ends_and_junction_clusters(&skel);
    let stats = prune_spurs(
        &mut skel,
        &distance_to_background(&mask),
        &PruneOptions::default(),
    );
    let (ends, hubs) = ends_and_junction_clusters(&skel);
    eprintln!("cylinder: raw (ends, hubs) {raw:?}, pruned {stats:?} → ({ends}, {hubs})");
    assert_eq!((ends, hubs), (2, 0));
    assert!(degrees(&skel).as_fortran_slice().iter().all(|&d| d <= 2));
    let vox = voxels(&skel);
    let off_axis = vox
        .iter()
        .map(|(p, _)| ((p.x - c.x).powi(2) + (p.y - c.y).powi(2)).sqrt())
        .fold(0.0, f64::max);
    let (zmin, zmax) = vox.iter().fold((f64::MAX, f64::MIN), |(a, b), (p, _)| {
        (a.min(p.z), b.max(p.z))
    });
    eprintln!(
        "cylinder: {} voxels, max off-axis {off_axis} mm, z {zmin}..{zmax}",
        vox.len()
    );
    // The axis passes through voxel centres: the skeleton lies on it.
    assert!(off_axis <= 0.5 + 1e-9, "max distance to axis {off_axis}");
    // It spans the cylinder, losing at most about one radius at each end.
    assert!(zmin <= z0 + r && zmax >= z1 - r, "z {zmin}..{zmax}");
}

#[test]
fn torus_gives_one_loop_on_the_core_circle() {
    let (major, minor) = (8.0, 2.5);
    let c = DVec3::new(11.0, 11.0, 5.0);
    let mask = mask_from([45, 45, 21], [0.5, 0.5, 0.5], |p| {
        let q = p - c;
        let rho = (q.x * q.x + q.y * q.y).sqrt() - major;
        rho * rho + q.z * q.z <= minor * minor
    });
    assert_eq!(topology(&mask).tunnels, 1);
    let skel = skeletonize(&mask);
    let t = topology(&skel);
    assert_eq!((t.components, t.tunnels, t.cavities), (1, 1, 0), "{t:?}");
    let (ends, hubs) = ends_and_junction_clusters(&skel);
    let worst = voxels(&skel)
        .iter()
        .map(|(p, _)| {
            let q = *p - c;
            let rho = (q.x * q.x + q.y * q.y).sqrt() - major;
            (rho * rho + q.z * q.z).sqrt()
        })
        .fold(0.0, f64::max);
    eprintln!("torus: (ends, hubs) ({ends}, {hubs}), max distance to core circle {worst} mm");
    assert_eq!(ends, 0);
    // Within one voxel diagonal of the core circle.
    assert!(worst <= 0.5 * 3f64.sqrt(), "{worst}");
}

#[test]
fn vessel_tree_skeleton_has_the_phantoms_end_points_and_junctions() {
    let ph = phantom::load("vessel-tree").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let mut skel = skeletonize(&mask);
    let t = topology(&skel);
    assert_eq!((t.components, t.tunnels, t.cavities), (1, 0, 0), "{t:?}");
    let raw = ends_and_junction_clusters(&skel);
    let stats = prune_spurs(
        &mut skel,
        &distance_to_background(&mask),
        &PruneOptions::default(),
    );
    let (ends, hubs) = ends_and_junction_clusters(&skel);
    eprintln!("vessel-tree: raw (ends, hubs) {raw:?}, pruned {stats:?} → ({ends}, {hubs})");
    // Truth from the phantom spec: trunk start, the right child's end and the two
    // grandchildren's ends are end points; the two bifurcations are junctions.
    assert_eq!((ends, hubs), (4, 2));
    assert_eq!(topology(&skel).components, 1);
}

/// Deterministic pseudo-random numbers.
struct Lcg(u64);
impl Lcg {
    fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn topology_is_preserved_on_random_blobs() {
    let mut rng = Lcg(2024);
    let mut kinds = [0usize; 3];
    for trial in 0..40 {
        let n = 24;
        // Unions of random balls and hollow shells (cavities), some ring-like (tunnels).
        let nballs = 2 + (rng.unit() * 6.0) as usize;
        let balls: Vec<(DVec3, f64, bool)> = (0..nballs)
            .map(|_| {
                (
                    DVec3::new(
                        3.0 + rng.unit() * 18.0,
                        3.0 + rng.unit() * 18.0,
                        3.0 + rng.unit() * 18.0,
                    ),
                    1.5 + rng.unit() * 5.0,
                    rng.unit() < 0.3,
                )
            })
            .collect();
        let mask = mask_from([n, n, n], [1.0, 1.0, 1.0], |p| {
            balls.iter().any(|&(c, r, shell)| {
                let d = (p - c).length();
                if shell {
                    d <= r && d >= r - 1.8
                } else {
                    d <= r
                }
            }) || (trial % 3 == 0 && {
                // A torus through the blob field adds tunnels.
                let q = p - DVec3::splat(12.0);
                let rho = (q.x * q.x + q.y * q.y).sqrt() - 7.0;
                rho * rho + q.z * q.z <= 2.0 * 2.0
            })
        });
        let before = topology(&mask);
        let skel = skeletonize(&mask);
        let after = topology(&skel);
        assert_eq!(before, after, "trial {trial}");
        kinds[0] += (before.components > 1) as usize;
        kinds[1] += (before.tunnels > 0) as usize;
        kinds[2] += (before.cavities > 0) as usize;
    }
    eprintln!("blobs with >1 component / tunnels / cavities: {kinds:?}");
    // The sample exercises every kind of topology.
    assert!(kinds.iter().all(|&k| k > 0), "{kinds:?}");
}

#[test]
fn voxel_count_is_comparable_to_scikit_image() {
    let Some(py) =
        python_support::python_with(&["numpy", "skimage"], "skimage skeleton comparison")
    else {
        return;
    };
    let ph = phantom::load("vessel-tree").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let ours = skeletonize(&mask);
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("mask.raw");
    std::fs::write(&raw, mask.as_fortran_slice()).unwrap();
    let [nx, ny, nz] = mask.dims();
    let script = format!(
        "import numpy as np\nfrom skimage.morphology import skeletonize\n\
         m = np.fromfile(r'{}', dtype=np.uint8).reshape(({nz},{ny},{nx}))\n\
         print(int((skeletonize(m) > 0).sum()))\n",
        raw.display()
    );
    let out = std::process::Command::new(py)
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: usize = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    let n_ours = ours.as_fortran_slice().iter().filter(|&&v| v != 0).count();
    eprintln!("vessel-tree skeleton voxels: ours {n_ours}, scikit-image {theirs}");
    // Both are one-voxel-thin curves along the same five branches; scan order and
    // the directional sub-iteration order differ, so counts differ slightly.
    let rel = (n_ours as f64 - theirs as f64).abs() / theirs as f64;
    // Measured: 138 vs 137 (0.7 %).
    assert!(rel <= 0.03, "ours {n_ours} vs skimage {theirs}");
}

#[test]
fn octant_values_of_single_voxel_and_full_block() {
    assert_eq!(octant_euler8(1), 1);
    assert_eq!(octant_euler8(0xff), 8 - 4 * 6 + 2 * 12 - 8);
    // A 2×2×2 block of voxels: χ = 1 = (sum over its 27 lattice vertices) / 8.
}

#[test]
fn isolated_and_end_points_are_not_simple_but_a_bump_is() {
    // Isolated voxel: deleting it removes a component.
    assert!(!is_simple(1 << 13));
    // A voxel bridging two opposite neighbours: deleting it splits the curve.
    assert!(!is_simple(
        (1 << 13) | (1 << nb(-1, 0, 0)) | (1 << nb(1, 0, 0))
    ));
    // A voxel on a flat 3×3 sheet (all dz = -1 slots set): deletable.
    let mut n = 1 << 13;
    for dy in -1..=1 {
        for dx in -1..=1 {
            n |= 1 << nb(dx, dy, -1);
        }
    }
    assert!(is_simple(n));
    // The centre of a 3×3 planar ring (centre's own plane, centre missing would make a
    // tunnel): with the ring present, deleting the centre opens a hole.
    let mut ring = 1 << 13;
    for dy in -1..=1 {
        for dx in -1..=1 {
            if (dx, dy) != (0, 0) {
                ring |= 1 << nb(dx, dy, 0);
            }
        }
    }
    assert!(!is_simple(ring));
}

#[test]
fn pruning_removes_short_spurs_and_keeps_long_branches() {
    // A line along i with a 2-voxel spur and a 10-voxel branch going +j.
    let g = Grid::new([40, 20, 3], [0.5, 0.5, 0.5], DVec3::ZERO);
    let mut skel = Volume::<u8>::zeros(g);
    for i in 2..38 {
        skel.data[[i, 2, 1]] = 1;
    }
    for j in 3..5 {
        skel.data[[10, j, 1]] = 1; // spur: 1.0 mm
    }
    for j in 3..13 {
        skel.data[[25, j, 1]] = 1; // branch: 5.0 mm
    }
    let radius = Volume::from_fortran_vec(g, vec![2.0; g.len()]);
    let before = topology(&skel);
    let stats = prune_spurs(&mut skel, &radius, &PruneOptions::default());
    assert_eq!(stats.spurs_removed, 1, "{stats:?}");
    assert!(stats.voxels_removed >= 2, "{stats:?}");
    assert_eq!(skel.data[[10, 4, 1]], 0);
    assert_eq!(skel.data[[25, 12, 1]], 1);
    assert_eq!(ends_and_junction_clusters(&skel), (3, 1));
    assert_eq!(topology(&skel), before);
}
