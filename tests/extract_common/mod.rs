//! Shared helpers of the extractor tests.
#![allow(dead_code)]
use glam::{DMat3, DVec3};
use medsurf::mesh::Mesh;
use medsurf::metrics::{enclosed_volume, topology, Topology};
use medsurf::volume::{Grid, Volume};

pub fn grid(dims: [usize; 3]) -> Grid {
    Grid::new(dims, [1.0; 3], DVec3::ZERO)
}

/// An anisotropic, oblique, left-handed grid.
pub fn oblique_grid(dims: [usize; 3]) -> Grid {
    let mut g = Grid::new(dims, [0.8, 0.8, 3.0], DVec3::new(-40.0, 12.5, 100.0));
    let r = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
    // Column 2 negated: left-handed.
    g.direction = DMat3::from_cols(r.x_axis, r.y_axis, -r.z_axis);
    assert!(g.is_left_handed());
    g
}

pub fn mask(dims: [usize; 3], f: impl FnMut(usize, usize, usize) -> bool) -> Volume<u8> {
    mask_on(grid(dims), f)
}

pub fn mask_on(g: Grid, mut f: impl FnMut(usize, usize, usize) -> bool) -> Volume<u8> {
    let [nx, ny, nz] = g.dims;
    let mut v = Vec::with_capacity(nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                v.push(f(i, j, k) as u8);
            }
        }
    }
    Volume::from_fortran_vec(g, v)
}

pub fn field_on(g: Grid, mut f: impl FnMut(usize, usize, usize) -> f32) -> Volume<f32> {
    let [nx, ny, nz] = g.dims;
    let mut v = Vec::with_capacity(nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                v.push(f(i, j, k));
            }
        }
    }
    Volume::from_fortran_vec(g, v)
}

/// Asserts closed, 2-manifold, consistently oriented, no unused vertex, positive volume
/// (when non-empty); returns the topology.
pub fn check(m: &Mesh) -> Topology {
    let t = check_topology(m);
    if m.num_faces() > 0 {
        assert!(
            enclosed_volume(m) > 0.0,
            "orientation: volume {}",
            enclosed_volume(m)
        );
    }
    t
}

/// As [`check`], but allows a zero enclosed volume (surfaces collapsed onto samples equal
/// to the iso value) up to rounding.
pub fn check_loose(m: &Mesh) -> Topology {
    let t = check_topology(m);
    let v = enclosed_volume(m);
    assert!(
        v >= -1e-6 * (m.num_faces() as f64).max(1.0),
        "orientation: volume {v}"
    );
    t
}

fn check_topology(m: &Mesh) -> Topology {
    let t = topology(m);
    assert_eq!(t.boundary_edges, 0, "{t:?}");
    assert_eq!(t.nonmanifold_edges, 0, "{t:?}");
    assert_eq!(t.nonmanifold_vertices, 0, "{t:?}");
    assert_eq!(t.inconsistent_edges, 0, "{t:?}");
    assert_eq!(t.vertices, m.num_vertices(), "unused vertices");
    for tri in &m.triangles {
        assert!(
            tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2],
            "degenerate index"
        );
    }
    t
}

pub fn count(v: &Volume<u8>) -> usize {
    v.as_fortran_slice().iter().filter(|&&x| x != 0).count()
}

/// 2 threads vs 1 thread.
pub fn in_pool<R: Send>(n: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}
