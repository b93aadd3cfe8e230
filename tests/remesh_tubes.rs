//! Quad rings along the vessel-tree tubes: every branch gets a tube of quads, angles near
//! 90°, vertices on the smoothed surface (close to the analytic one), outward orientation,
//! each tube an annulus.

mod python_support;

use glam::DVec3;
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::Mesh;
use medsurf::metrics;
use medsurf::phantom;
use medsurf::remesh::centreline::{centreline_graph, CentrelineOptions};
use medsurf::remesh::decompose::{decompose, DecomposeOptions};
use medsurf::remesh::distance_transform::distance_to_background;
use medsurf::remesh::skeleton::{prune_spurs, skeletonize, PruneOptions};
use medsurf::remesh::tubes::{tube_rings, TubeOptions};
use medsurf::smooth::{smooth, Constraint, SmoothOptions};

#[test]
fn vessel_tree_tubes_are_well_shaped_quad_annuli_on_the_surface() {
    let ph = phantom::load("vessel-tree").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let dist = distance_to_background(&mask);
    let mut skel = skeletonize(&mask);
    prune_spurs(&mut skel, &dist, &PruneOptions::default());
    let graph = centreline_graph(&skel, &dist, &CentrelineOptions::default());
    let raw = marching_cubes(&mask, &McOptions::default());
    let (surf, _) = smooth(&raw, &SmoothOptions::default(), &Constraint::default());
    let dec = decompose(&surf, &graph, &DecomposeOptions::default());
    let t0 = std::time::Instant::now();
    let (pm, tubes) = tube_rings(&surf, &dec, &graph, &TubeOptions::default());
    eprintln!("tube_rings: {:?} (not asserted)", t0.elapsed());
    assert_eq!(tubes.len(), graph.branches.len(), "every branch meshed");
    for t in &tubes {
        eprintln!(
            "branch {}: {} rings × {} vertices",
            t.branch, t.rings, t.ring_vertices
        );
        assert!(t.rings >= 2 && t.ring_vertices >= 8, "{t:?}");
    }
    // Angles.
    let mut dev_sum = 0.0;
    let (mut amin, mut amax) = (180.0f64, 0.0f64);
    let mut hist = [0usize; 6]; // |angle − 90| in 5° bins, last ≥ 25°
    for f in 0..pm.num_faces() {
        assert_eq!(pm.face(f).len(), 4);
        let a = pm.corner_angles(f);
        let s: f64 = a.iter().sum();
        assert!(
            (s - 360.0).abs() < 20.0,
            "face {f}: angles {a:?} (non-planar)"
        );
        for &x in &a {
            amin = amin.min(x);
            amax = amax.max(x);
            dev_sum += (x - 90.0).abs();
            hist[(((x - 90.0).abs() / 5.0) as usize).min(5)] += 1;
        }
    }
    let mean_dev = dev_sum / (4 * pm.num_faces()) as f64;
    eprintln!(
        "{} quads: angles {amin:.1}..{amax:.1}°, mean |angle − 90°| {mean_dev:.2}°, histogram (5° bins) {hist:?}",
        pm.num_faces()
    );
    assert!(mean_dev <= 15.0 && amin >= 30.0 && amax <= 150.0);
    // Vertices on the surface: distance to the analytic solid's boundary.
    let dmax = pm
        .positions
        .iter()
        .map(|p| ph.sdf(1, p.as_dvec3()).abs())
        .fold(0.0, f64::max);
    // Issue 8's bound: half a voxel.
    let half = 0.5
        * ph.grid
            .spacing
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
    eprintln!("max |sdf| at tube vertices {dmax:.3} mm (half voxel {half:.3})");
    assert!(dmax <= half, "{dmax}");
    // Outward orientation: each quad's normal points away from the nearest axis point.
    let axis: Vec<DVec3> = graph
        .branches
        .iter()
        .flat_map(|b| b.points.clone())
        .collect();
    let mut inward = 0;
    let mut tri = Mesh {
        positions: pm.positions.clone(),
        ..Default::default()
    };
    for f in 0..pm.num_faces() {
        let v = pm.face(f);
        let p: Vec<DVec3> = v
            .iter()
            .map(|&i| pm.positions[i as usize].as_dvec3())
            .collect();
        let n = (p[2] - p[0]).cross(p[3] - p[1]);
        let c = (p[0] + p[1] + p[2] + p[3]) / 4.0;
        let a = axis
            .iter()
            .min_by(|x, y| (**x - c).length().total_cmp(&(**y - c).length()))
            .unwrap();
        inward += (n.dot(c - *a) <= 0.0) as usize;
        tri.triangles.push([v[0], v[1], v[2]]);
        tri.triangles.push([v[0], v[2], v[3]]);
    }
    assert_eq!(inward, 0, "quads facing the centreline");
    let t = metrics::topology(&tri);
    eprintln!("tubes as triangles: {t:?}");
    assert!(t.manifold());
    assert_eq!(t.components, tubes.len());
    assert_eq!(t.euler, 0, "a union of annuli");

    // The quads open in VTK with the `region` and `cell_type` arrays.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tubes.vtp");
    medsurf::io::vtk::write_poly_vtp(&path, &pm, &Default::default()).unwrap();
    let Some(py) = python_support::python_with(&["vtk"], "VTK read of the quad tubes") else {
        return;
    };
    let script = format!(
        "import vtk\nr = vtk.vtkXMLPolyDataReader()\nr.SetFileName(r'{}')\nr.Update()\n\
         d = r.GetOutput()\nreg = d.GetCellData().GetArray('region')\n\
         ct = d.GetCellData().GetArray('cell_type')\n\
         sizes = set(d.GetCell(i).GetNumberOfPoints() for i in range(d.GetNumberOfCells()))\n\
         print(d.GetNumberOfCells(), reg.GetNumberOfTuples(), ct.GetNumberOfTuples(), \
         int(reg.GetRange()[1]), sorted(sizes))\n",
        path.display()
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
    let got = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let nf = pm.num_faces();
    assert_eq!(got, format!("{nf} {nf} {nf} {} [4]", tubes.len() - 1));
}
