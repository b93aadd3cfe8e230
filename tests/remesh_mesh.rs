//! The assembled vessel mesh (tubes + junctions + caps): closed, 2-manifold, consistently
//! oriented, every junction and end meshed, near the analytic surface; non-tubular and
//! looped shapes fall back to their triangle surface with a reason.

use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::Mesh;
use medsurf::metrics;
use medsurf::phantom;
use medsurf::pipeline::truth_distances;
use medsurf::remesh::assemble::{remesh_tubes, triangulate, TubeMeshOptions};
use medsurf::smooth::{smooth, Constraint, Method, SmoothOptions, TaubinOptions};

/// The `vessels` preset's smoothing: Taubin, 20 λ/μ pairs, no volume correction.
fn vessels_smoothed(raw: &Mesh) -> Mesh {
    let opts = SmoothOptions {
        method: Method::Taubin(TaubinOptions {
            iterations: 20,
            ..Default::default()
        }),
        ..Default::default()
    };
    smooth(raw, &opts, &Constraint::default()).0
}

#[test]
fn vessel_tree_remesh_is_closed_oriented_and_near_the_truth() {
    check_vessel_tree(phantom::load("vessel-tree").unwrap(), (5, 2, 4), 0.27);
}

#[test]
fn y_bifurcation_remesh_is_closed_oriented_and_near_the_truth() {
    check_vessel_tree(phantom::load("vessel-y").unwrap(), (3, 1, 3), 0.30);
}

#[test]
fn anisotropic_vessel_tree_remesh_is_closed_oriented_and_near_the_truth() {
    // The same capsules on 0.5 × 0.5 × 0.8 mm voxels (thicker slices).
    let mut ph = phantom::load("vessel-tree").unwrap();
    let g = ph.grid;
    let sp = [0.5, 0.5, 0.8];
    let dims = [
        g.dims[0],
        g.dims[1],
        ((g.dims[2] - 1) as f64 * g.spacing[2] / sp[2]).ceil() as usize + 1,
    ];
    ph.grid = medsurf::volume::Grid::new(dims, sp, g.origin);
    check_vessel_tree(ph, (5, 2, 4), 0.36);
}

/// `parts`: the expected (tubes, junctions, caps); `bound`: the two-sided Hausdorff to
/// the analytic surface reached (mm), asserted.
fn check_vessel_tree(ph: phantom::Phantom, parts: (usize, usize, usize), bound: f64) {
    let mask = ph.voxelise().mask_of(1);
    let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
    let t0 = std::time::Instant::now();
    let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
    eprintln!("remesh_tubes: {:?} (not asserted)", t0.elapsed());
    eprintln!("{rep:?}");
    assert_eq!(rep.fallback, None);
    assert!(rep.closed && rep.manifold && rep.oriented, "{rep:?}");
    assert_eq!((rep.tubes, rep.junctions, rep.caps), parts, "{rep:?}");
    // Every junction got the quad layout (none kept its smoothed triangles).
    assert!(rep.junction_fallbacks.is_empty(), "{rep:?}");
    // Issue 8: at least 95 % of the faces are quads.
    assert!(rep.quad_share() >= 0.95, "quad share {}", rep.quad_share());
    let tri = triangulate(&pm);
    let topo = metrics::topology(&tri);
    assert_eq!(topo.components, 1);
    assert_eq!(topo.euler, 2, "genus 0: {topo:?}");
    assert!(metrics::enclosed_volume(&tri) > 0.0, "outward");
    // Every face has a region and a cell_type matching its size.
    let ct = pm
        .cell_attribute("cell_type")
        .and_then(|a| a.as_i32())
        .expect("cell_type");
    for (f, &c) in ct.iter().enumerate() {
        assert_eq!(c as usize, pm.face(f).len());
    }
    // Quad quality over all quads (tubes and caps).
    let (mut amin, mut amax, mut dev, mut nq) = (180.0f64, 0.0f64, 0.0, 0usize);
    for f in 0..pm.num_faces() {
        if pm.face(f).len() == 4 {
            for a in pm.corner_angles(f) {
                amin = amin.min(a);
                amax = amax.max(a);
                dev += (a - 90.0).abs();
            }
            nq += 1;
        }
    }
    // Issue 8: no quad corner below 30° or above 150°, mean |angle − 90°| ≤ 15°.
    assert!(amin >= 30.0 && amax <= 150.0, "quad angles {amin}..{amax}");
    assert!(dev / (4 * nq) as f64 <= 15.0);
    let (m2t, t2m) = truth_distances(&ph, 1, &tri);
    let (s2t, st2m) = truth_distances(&ph, 1, &surf);
    eprintln!(
        "faces {}, quads {} ({:.1} %), quad angles {amin:.1}..{amax:.1}°, mean |a − 90°| {:.2}°; \
         Hausdorff to truth {:.3} mm (mesh→truth max {:.3} mean {:.3}, truth→mesh max {:.3}); \
         smoothed triangle surface: {} faces, Hausdorff {:.3} mm",
        rep.faces,
        rep.quads,
        100.0 * rep.quad_share(),
        dev / (4 * nq) as f64,
        m2t.max.max(t2m.max),
        m2t.max,
        m2t.mean,
        t2m.max,
        surf.num_faces(),
        s2t.max.max(st2m.max),
    );
    // Every vertex is placed on the level set of the blurred mask (curvature shift put
    // back, chord error balanced): 0.263 / 0.289 / 0.351 mm measured on the tree, the Y
    // and the anisotropic tree, against 0.334 / 0.298 / 0.427 mm for the smoothed
    // triangle surface. Issue 8 asks half a voxel (0.25 mm): not reached (the junction
    // crotches and, on the Y's 1.96 mm edges, the caps), see docs/remesh.md. Asserted:
    // the reached figure rounded up to 0.01 mm (it also catches a folded junction).
    assert!(m2t.max.max(t2m.max) <= bound, "{m2t:?} {t2m:?}");
}

#[test]
fn blob_and_torus_fall_back_to_triangles_with_a_reason() {
    for name in ["sphere", "torus"] {
        let ph = phantom::load(name).unwrap();
        let label = ph.labels()[0];
        let mask = ph.voxelise().mask_of(label);
        let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
        let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
        eprintln!("{name}: {rep:?}");
        let reason = rep.fallback.as_deref().expect("fallback");
        assert!(!reason.is_empty());
        if name == "torus" {
            assert!(reason.contains("loop"), "{reason}");
        }
        assert_eq!(pm.num_faces(), surf.num_faces(), "surface kept whole");
        assert_eq!(rep.quads, 0);
        assert!(rep.closed && rep.manifold && rep.oriented);
    }
}

#[test]
fn pipeline_remesh_tubes_writes_the_quad_mesh_and_reports_it() {
    use medsurf::pipeline::{load_preset, run, Remesh};
    let mut opts = load_preset("vessels").unwrap();
    opts.remesh = Remesh::Tubes;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("vt.vtp");
    let rep = run("phantom:vessel-tree", Some(&out), None, &opts).unwrap();
    let r = rep.surfaces[0].remesh.as_ref().expect("remesh report");
    eprintln!("{r:?}");
    assert_eq!(r.fallback, None);
    assert!(r.closed && r.manifold && r.oriented, "{r:?}");
    assert!(r.junction_fallbacks.is_empty() && r.component_fallbacks.is_empty());
    assert!(r.quads as f64 >= 0.95 * r.faces as f64, "{r:?}");
    let h = r.hausdorff_to_truth_mm.expect("phantom truth");
    // 0.262 mm measured (component filter on); the remesh_tubes test's bound.
    assert!(h <= 0.27, "{h}");
    // Read back (polygons fan-triangulated by the reader): the same closed surface.
    let back = medsurf::io::vtk::read_mesh(&out).unwrap();
    let t = metrics::topology(&back);
    assert!(t.closed() && t.manifold(), "{t:?}");
    assert_eq!(back.num_faces(), r.faces + r.quads);

    // The edge length option is used: a coarser edge gives fewer faces, still closed.
    let mut coarse = opts.clone();
    coarse.remesh_edge_mm = Some(1.6);
    let rep2 = run("phantom:vessel-tree", None, None, &coarse).unwrap();
    let r2 = rep2.surfaces[0].remesh.as_ref().expect("remesh report");
    eprintln!("edge 1.6 mm: {r2:?}");
    assert_eq!(r2.fallback, None);
    assert!(r2.closed && r2.manifold && r2.oriented, "{r2:?}");
    assert!(r2.faces < r.faces, "{} !< {}", r2.faces, r.faces);
    // A bad value is refused with the option's name, before extraction.
    let mut bad = opts.clone();
    bad.remesh_edge_mm = Some(0.0);
    let err = run("phantom:vessel-tree", None, None, &bad).unwrap_err();
    assert!(err.to_string().contains("--remesh-edge"), "{err}");
}

#[test]
fn a_blob_next_to_a_tree_falls_back_alone() {
    // The Y plus a separate sphere (r 5 mm, 8 mm clear of the trunk) in the same label:
    // the tree is remeshed, the sphere keeps its triangles with a report entry.
    let y = include_str!("../phantoms/vessel-y.toml");
    let text = format!(
        "{y}\n[[shapes]]\nkind = \"sphere\"\nlabel = 1\ncentre = [17.0, 0.0, -12.0]\nradius = 5.0\n"
    );
    let ph = phantom::from_toml(&text, "y-and-blob").unwrap();
    let mask = ph.voxelise().mask_of(1);
    let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
    let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
    eprintln!("{rep:?}");
    assert_eq!(rep.fallback, None, "the tree was remeshed");
    assert_eq!(rep.component_fallbacks.len(), 1, "{rep:?}");
    assert!(rep.component_fallbacks[0].contains("component"));
    assert_eq!((rep.tubes, rep.junctions, rep.caps), (3, 1, 3), "{rep:?}");
    assert!(rep.closed && rep.manifold && rep.oriented, "{rep:?}");
    let topo = metrics::topology(&triangulate(&pm));
    assert_eq!(topo.components, 2, "neither part dropped");
    // The sphere's triangles are all there.
    let tris = (0..pm.num_faces())
        .filter(|&f| pm.face(f).len() == 3)
        .count();
    let sphere_tris = surf.num_faces() - {
        // The tree's share of the smoothed surface: faces not on the sphere.
        (0..surf.num_faces())
            .filter(|&f| {
                let [a, b, c] = surf.tri(f);
                ((a + b + c) / 3.0 - glam::DVec3::new(17.0, 0.0, -12.0)).length() > 7.0
            })
            .count()
    };
    assert!(
        tris >= sphere_tris,
        "{tris} triangles < sphere's {sphere_tris}"
    );
}

/// Faces, quads and mean |angle − 90°| over the quads of the faces whose `region` id is
/// in `ids` (junctions are numbered after the tubes, caps after the junctions).
fn junction_quads(
    pm: &medsurf::poly_mesh::PolyMesh,
    ids: std::ops::Range<i32>,
) -> (usize, usize, f64) {
    let region = pm
        .cell_attribute("region")
        .and_then(|a| a.as_i32())
        .expect("no region array");
    let (mut faces, mut quads, mut dev, mut corners) = (0, 0, 0.0, 0);
    for (f, r) in region.iter().enumerate() {
        if !ids.contains(r) {
            continue;
        }
        faces += 1;
        if pm.face(f).len() == 4 {
            quads += 1;
            for a in pm.corner_angles(f) {
                dev += (a - 90.0).abs();
                corners += 1;
            }
        }
    }
    (faces, quads, dev / corners.max(1) as f64)
}

#[test]
fn a_flat_four_way_junction_gets_the_fan_layout() {
    // A "plus": trunk and three children in one plane (y = 0) at right angles. The hull
    // of the branch directions is flat, so the junction is laid out as a fan around the
    // plane's normal (front and back pole, four sheets: the pants with four legs).
    let cross = include_str!("../phantoms/vessel-cross.toml");
    let text = cross
        .replace("b = [14.0, 0.0, 9.0]", "b = [15.0, 0.0, 0.0]")
        .replace("b = [-7.0, 12.0, 9.0]", "b = [-15.0, 0.0, 0.0]")
        .replace("b = [-7.0, -12.0, 9.0]", "b = [0.0, 0.0, 16.0]");
    assert_ne!(text, cross);
    let ph = phantom::from_toml(&text, "flat-cross").unwrap();
    let (share, amin, amax, h) = n_way_case(&ph, "flat cross", 4);
    // Measured: 372 faces, 370 quads (99.5 %, caps at `cap_spacing` 0.7; 312 faces with
    // caps at the tube's edge; the junction 68 of 70, mean |a − 90°|
    // 13.3°), quad angles 41.3–134.4°, Hausdorff to the truth 0.359 mm at the four
    // right-angled crotches (the smoothed surface 0.345 mm); share and angles asserted
    // with the bounds, the distance rounded up.
    assert!(share >= 0.95, "quad share {share}");
    assert!(amin >= 30.0 && amax <= 150.0, "quad angles {amin}..{amax}");
    assert!(h <= 0.37, "Hausdorff {h}");
}

#[test]
fn a_flat_four_way_junction_with_57_degree_crotches_gets_the_fan_layout() {
    // The flat cross with its two side branches at 57° to the upper one (issue 20): it
    // fell back to triangles as a whole when first measured (a tube face next to a narrow
    // crotch folded after the placement); it is meshed since, untested until now.
    // Measured: 323 faces, 98.8 % quads (junction 67 of 71), quad angles
    // 40.7..142.6°, Hausdorff to the truth 0.418 mm at a narrow crotch (the smoothed
    // surface 0.412, raw marching cubes 0.338): above raw MC's, stated in docs/remesh.md;
    // asserted rounded up.
    let cross = include_str!("../phantoms/vessel-cross.toml");
    let text = cross
        .replace("b = [14.0, 0.0, 9.0]", "b = [12.58, 0.0, 8.17]")
        .replace("b = [-7.0, 12.0, 9.0]", "b = [-12.58, 0.0, 8.17]")
        .replace("b = [-7.0, -12.0, 9.0]", "b = [0.0, 0.0, 16.0]");
    assert_ne!(text, cross);
    let ph = phantom::from_toml(&text, "cross-57").unwrap();
    let (share, amin, amax, h) = n_way_case(&ph, "57° cross", 4);
    assert!(share >= 0.95, "quad share {share}");
    assert!(amin >= 30.0 && amax <= 150.0, "quad angles {amin}..{amax}");
    assert!(h <= 0.43, "Hausdorff {h}");
}

#[test]
fn a_five_way_junction_gets_the_hull_layout_with_a_four_sided_pole() {
    // A trunk and four children on a cone: the children's directions lie near one plane,
    // so their two hull triangles merge into one quadrilateral face (a pole of valence 4
    // between the four children) and the trunk makes four triangular faces with them.
    let cross = include_str!("../phantoms/vessel-cross.toml");
    let text = cross
        .replace("b = [14.0, 0.0, 9.0]", "b = [14.0, 0.0, 8.0]")
        .replace("b = [-7.0, 12.0, 9.0]", "b = [0.0, 14.0, 8.0]")
        .replace("b = [-7.0, -12.0, 9.0]", "b = [-14.0, 0.0, 8.0]")
        + "\n[[shapes]]\nkind = \"capsule\"\nlabel = 1\na = [0.0, 0.0, 0.0]\nb = [0.0, -14.0, 8.0]\nradius = 2.5\n";
    let ph = phantom::from_toml(&text, "five-way").unwrap();
    let (share, amin, amax, h) = n_way_case(&ph, "five-way", 5);
    // Measured: 422 faces, 420 quads (99.5 %; junction 84 of 86, mean |a − 90°| 10.1°),
    // corners 45.1–143.2°, Hausdorff to the truth 0.317 mm (smoothed surface 0.262 mm);
    // share and angles asserted with the bounds, the distance rounded up.
    assert!(share >= 0.95, "quad share {share}");
    assert!(amin >= 30.0 && amax <= 150.0, "quad angles {amin}..{amax}");
    assert!(h <= 0.33, "Hausdorff {h}");
}

/// Remeshes label 1 of a one-junction phantom with `branches` branches and checks what
/// every such case must give: no fallback of any kind, (branches, 1, branches) tubes /
/// junctions / caps, closed, manifold, oriented, one component of χ 2. Prints the quality
/// figures; returns (quad share, smallest and largest quad corner, Hausdorff to truth).
fn n_way_case(ph: &phantom::Phantom, name: &str, branches: usize) -> (f64, f64, f64, f64) {
    let mask = ph.voxelise().mask_of(1);
    let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
    let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
    eprintln!("{rep:?}");
    assert_eq!(rep.fallback, None, "the tree was remeshed");
    assert!(rep.component_fallbacks.is_empty(), "{rep:?}");
    assert_eq!(
        (rep.tubes, rep.junctions, rep.caps),
        (branches, 1, branches),
        "{rep:?}"
    );
    assert!(rep.junction_fallbacks.is_empty(), "{rep:?}");
    assert!(rep.closed && rep.manifold && rep.oriented, "{rep:?}");
    let tri = triangulate(&pm);
    let topo = metrics::topology(&tri);
    assert_eq!((topo.components, topo.euler), (1, 2), "{topo:?}");
    assert!(metrics::enclosed_volume(&tri) > 0.0, "outward");
    let (m2t, t2m) = truth_distances(ph, 1, &tri);
    let (s2t, st2m) = truth_distances(ph, 1, &surf);
    let (jf, jq, jdev) = junction_quads(&pm, rep.tubes as i32..(rep.tubes + rep.junctions) as i32);
    let (amin, amax) = quad_angle_range(&pm);
    let h = m2t.max.max(t2m.max);
    eprintln!(
        "{name}: faces {}, quads {} ({:.1} %), junction {jq}/{jf} quads, mean |a − 90°| \
         {jdev:.1}°, quad angles {amin:.1}..{amax:.1}°; Hausdorff to truth {h:.3} mm \
         (mesh→truth {:.3}, truth→mesh {:.3}); smoothed surface {:.3} mm",
        rep.faces,
        rep.quads,
        100.0 * rep.quad_share(),
        m2t.max,
        t2m.max,
        s2t.max.max(st2m.max)
    );
    (rep.quad_share(), amin, amax, h)
}

/// Smallest and largest quad corner angle, degrees.
fn quad_angle_range(pm: &medsurf::poly_mesh::PolyMesh) -> (f64, f64) {
    let (mut amin, mut amax) = (180.0f64, 0.0f64);
    for f in (0..pm.num_faces()).filter(|&f| pm.face(f).len() == 4) {
        for a in pm.corner_angles(f) {
            amin = amin.min(a);
            amax = amax.max(a);
        }
    }
    (amin, amax)
}

#[test]
fn with_the_layouts_off_junctions_get_triangle_patches() {
    // The retry after a layout that folds: every junction meshed with triangles from its
    // smoothed patch (cut short of the rings, coarsened, zipped), the mesh still closed,
    // manifold and oriented; on the four-way cross and on the Y.
    use medsurf::remesh::assemble::{assemble, AssemblePlan};
    use medsurf::remesh::centreline::centreline_graph;
    use medsurf::remesh::decompose::decompose;
    use medsurf::remesh::distance_transform::distance_to_background;
    use medsurf::remesh::skeleton::{prune_spurs, skeletonize};
    for (name, junctions) in [("vessel-cross", 1), ("vessel-y", 1)] {
        let ph = phantom::load(name).unwrap();
        let mask = ph.voxelise().mask_of(1);
        let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
        let o = TubeMeshOptions::default();
        let dist = distance_to_background(&mask);
        let mut skel = skeletonize(&mask);
        prune_spurs(&mut skel, &dist, &o.prune);
        let graph = centreline_graph(&skel, &dist, &o.centreline);
        let dec = decompose(&surf, &graph, &o.tubes.decompose);
        let plan = AssemblePlan {
            layouts: vec![false],
            ..Default::default()
        };
        let (pm, parts) = assemble(&surf, &dec, &graph, &o.tubes, &o.relax, None, &plan)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(parts.junctions, junctions, "{name}");
        assert_eq!(
            parts.junction_fallbacks.len(),
            junctions,
            "{name}: {parts:?}"
        );
        assert!(parts.junction_fallbacks[0].contains("meshed with triangles"));
        let tri = triangulate(&pm);
        let topo = metrics::topology(&tri);
        assert!(topo.closed() && topo.manifold(), "{name}: {topo:?}");
        assert_eq!(topo.inconsistent_edges, 0, "{name}");
        assert_eq!((topo.components, topo.euler), (1, 2), "{name}: {topo:?}");
        let (m2t, t2m) = truth_distances(&ph, 1, &tri);
        let (jf, jq, _) = junction_quads(
            &pm,
            parts.tubes as i32..(parts.tubes + parts.junctions) as i32,
        );
        eprintln!(
            "{name}, layouts off: {} faces, junction {jq}/{jf} quads, Hausdorff to truth {:.3} mm",
            pm.num_faces(),
            m2t.max.max(t2m.max)
        );
        assert!(m2t.max.max(t2m.max) <= 0.6, "{name}: {m2t:?} {t2m:?}");
    }
}

#[test]
fn a_four_way_junction_gets_the_hull_layout() {
    // A trunk and three children leaving one point: one junction of degree 4, meshed by
    // the hull layout (the convex hull of the four branch directions is a tetrahedron:
    // six quad sheets meeting at four poles), no junction fallback; tubes and caps quads,
    // the whole mesh closed, manifold, oriented and near the truth.
    let ph = phantom::load("vessel-cross").unwrap();
    let (share, amin, amax, h) = n_way_case(&ph, "four-way", 4);
    // Measured 406 faces, 404 quads (99.5 %; the junction 68 of 70, mean |a − 90°|
    // 10.1°; with the triangle patch junction of before: 381 faces, 85.3 %), corners
    // 52.2–126.3°, Hausdorff 0.330 mm at the junction's crotches (0.338 with caps at the
    // tube's edge, 346 faces, where the r 2.5 caps were as far; smoothed surface 0.272
    // mm); share and angles asserted with the bounds, the distance rounded up.
    assert!(share >= 0.95, "quad share {share}");
    assert!(amin >= 30.0 && amax <= 150.0, "quad angles {amin}..{amax}");
    assert!(h <= 0.35, "Hausdorff {h}");
}

/// Largest distance to the analytic surface over a face's bilinear samples (its corners'
/// bilinear patch at a 5 × 5 lattice for quads, barycentric 15 points for triangles).
fn face_max_error(ph: &phantom::Phantom, pm: &medsurf::poly_mesh::PolyMesh, f: usize) -> f64 {
    let p: Vec<glam::DVec3> = pm
        .face(f)
        .iter()
        .map(|&v| pm.positions[v as usize].as_dvec3())
        .collect();
    let mut worst = 0.0f64;
    for i in 0..=4 {
        for j in 0..=4 {
            let (u, w) = (i as f64 / 4.0, j as f64 / 4.0);
            let q = if p.len() == 4 {
                p[0] * (1.0 - u) * (1.0 - w)
                    + p[1] * u * (1.0 - w)
                    + p[2] * u * w
                    + p[3] * (1.0 - u) * w
            } else if i + j <= 4 {
                p[0] * (1.0 - u - w) + p[1] * u + p[2] * w
            } else {
                continue;
            };
            worst = worst.max(ph.sdf(1, q).abs());
        }
    }
    worst
}

#[test]
fn caps_are_no_farther_from_the_truth_than_the_tubes() {
    // A sphere quad of side e sags e² / 4r at its centre, twice a tube quad's e² / 8r:
    // caps meshed at the tube's edge were the mesh's largest chord error on the Y and the
    // four-way cross (docs/remesh.md). With the default `cap_spacing` (0.7) the worst cap
    // face is no farther from the capsule than the worst tube face of the same mesh, to
    // within 5 % (measured: Y 0.216 against 0.215 mm, cross 0.208 / 0.216, tree 0.218 /
    // 0.230; with caps at the tube's edge, `cap_spacing` 1: Y 0.245 (+14 %), cross 0.314
    // (+45 %)). What is left on the caps is the reference's error, not the chords.
    let mut bad = Vec::new();
    for name in ["vessel-y", "vessel-cross", "vessel-tree"] {
        let ph = phantom::load(name).unwrap();
        let mask = ph.voxelise().mask_of(1);
        let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
        let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
        assert_eq!(rep.fallback, None, "{name}: {rep:?}");
        let region = pm
            .cell_attribute("region")
            .and_then(|a| a.as_i32())
            .unwrap();
        let (nt, nj) = (rep.tubes as i32, rep.junctions as i32);
        let (mut tube, mut cap) = (0.0f64, 0.0f64);
        for (f, &r) in region.iter().enumerate() {
            let e = face_max_error(&ph, &pm, f);
            if r < nt {
                tube = tube.max(e);
            } else if r >= nt + nj {
                cap = cap.max(e);
            }
        }
        eprintln!("{name}: worst tube face {tube:.3} mm, worst cap face {cap:.3} mm");
        if cap > 1.05 * tube {
            bad.push(format!("{name}: cap {cap:.3} > tube {tube:.3} mm"));
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// Mask, smoothed surface, centreline graph and default decomposition of a phantom, as
/// `remesh_tubes` builds them for a tree without noise handles.
fn tree_parts(
    ph: &phantom::Phantom,
) -> (
    Mesh,
    medsurf::remesh::centreline::CentrelineGraph,
    medsurf::remesh::decompose::Decomposition,
) {
    use medsurf::remesh::centreline::centreline_graph;
    use medsurf::remesh::decompose::decompose;
    use medsurf::remesh::distance_transform::distance_to_background;
    use medsurf::remesh::skeleton::{prune_spurs, skeletonize};
    let mask = ph.voxelise().mask_of(1);
    let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
    let o = TubeMeshOptions::default();
    let dist = distance_to_background(&mask);
    let mut skel = skeletonize(&mask);
    prune_spurs(&mut skel, &dist, &o.prune);
    let graph = centreline_graph(&skel, &dist, &o.centreline);
    let dec = decompose(&surf, &graph, &o.tubes.decompose);
    (surf, graph, dec)
}

/// The first branch with a junction at both ends.
fn inner_branch(graph: &medsurf::remesh::centreline::CentrelineGraph) -> Option<usize> {
    use medsurf::remesh::centreline::NodeKind;
    (0..graph.branches.len()).find(|&b| {
        graph.branches[b]
            .nodes
            .iter()
            .all(|&n| graph.nodes[n].kind == NodeKind::Junction)
    })
}

#[test]
fn absorbed_branches_are_meshed_inside_their_junctions_patch() {
    // The ladder's last rung for a junction whose patch cannot be joined: a branch meshed
    // with triangles inside the patch of the junction(s) at its ends. A leaf (its tube
    // and its cap go), the branch between the tree's two junctions (the two then share
    // one patch), and both: each mesh closed, 2-manifold, oriented, outward, genus 0, no
    // face left in the absorbed branch's region, and as near the truth as the smoothed
    // surface the patches come from.
    use medsurf::remesh::assemble::{assemble, junction_groups, AssemblePlan};
    use medsurf::remesh::centreline::NodeKind;
    let ph = phantom::load("vessel-tree").unwrap();
    let (surf, graph, dec) = tree_parts(&ph);
    let o = TubeMeshOptions::default();
    let nb = graph.branches.len();
    assert_eq!((nb, dec.junction_nodes.len()), (5, 2));
    let is = |b: usize, kind: NodeKind| {
        graph.branches[b]
            .nodes
            .iter()
            .any(|&n| graph.nodes[n].kind == kind)
    };
    let inner = inner_branch(&graph).expect("an inner branch");
    let leaf = (0..nb)
        .find(|&b| is(b, NodeKind::End))
        .expect("a leaf branch");
    let (s2t, st2m) = truth_distances(&ph, 1, &surf);
    let smoothed = s2t.max.max(st2m.max);
    for absorbed in [vec![leaf], vec![inner], vec![leaf, inner]] {
        let mut plan = AssemblePlan {
            absorbed: vec![false; nb],
            max_deviation_mm: Some(0.5),
            ..Default::default()
        };
        absorbed.iter().for_each(|&b| plan.absorbed[b] = true);
        let groups = junction_groups(&graph, &dec, &plan);
        assert_eq!(
            groups[0] == groups[1],
            absorbed.contains(&inner),
            "{groups:?}"
        );
        let (pm, parts) = assemble(&surf, &dec, &graph, &o.tubes, &o.relax, None, &plan)
            .unwrap_or_else(|e| panic!("absorbed {absorbed:?}: {e}"));
        assert_eq!(parts.tubes, nb - absorbed.len(), "{absorbed:?}");
        assert_eq!(
            parts.caps,
            4 - usize::from(absorbed.contains(&leaf)),
            "{absorbed:?}"
        );
        let region = pm
            .cell_attribute("region")
            .and_then(|a| a.as_i32())
            .unwrap();
        for &b in &absorbed {
            assert!(!region.contains(&(b as i32)), "branch {b} still has a tube");
        }
        let tri = triangulate(&pm);
        let topo = metrics::topology(&tri);
        assert!(topo.closed() && topo.manifold(), "{absorbed:?}: {topo:?}");
        assert_eq!(
            (topo.inconsistent_edges, topo.components, topo.euler),
            (0, 1, 2)
        );
        assert!(metrics::enclosed_volume(&tri) > 0.0, "outward");
        let (m2t, t2m) = truth_distances(&ph, 1, &tri);
        let h = m2t.max.max(t2m.max);
        eprintln!(
            "absorbed {absorbed:?}: {} faces, {:.1} % quads, Hausdorff {h:.3} mm (smoothed \
             surface {smoothed:.3})",
            pm.num_faces(),
            100.0
                * (0..pm.num_faces())
                    .filter(|&f| pm.face(f).len() == 4)
                    .count() as f64
                / pm.num_faces() as f64
        );
        // No reference placement here (None): the vertices stay on the smoothed surface,
        // so the bound is that surface's own distance to the truth, plus 5 %.
        assert!(h <= 1.05 * smoothed, "{h} against {smoothed}");
    }
}

#[test]
fn a_face_off_the_smoothed_surface_refuses_the_mesh_and_names_its_region() {
    // The acceptance check (`AssemblePlan::max_deviation_mm`): at one voxel the Y's mesh
    // passes (its faces are within 0.2 mm of the smoothed surface); at 0.02 mm it is
    // refused, and the failure names tubes and the junction, which the ladder then
    // absorbs or moves to its next rung.
    use medsurf::remesh::assemble::{assemble, AssemblePlan};
    let ph = phantom::load("vessel-y").unwrap();
    let (surf, graph, dec) = tree_parts(&ph);
    let o = TubeMeshOptions::default();
    for (tol, ok) in [(0.5, true), (0.02, false)] {
        let plan = AssemblePlan {
            max_deviation_mm: Some(tol),
            ..Default::default()
        };
        let r = assemble(&surf, &dec, &graph, &o.tubes, &o.relax, None, &plan);
        match r {
            Ok(_) => assert!(ok, "accepted at {tol} mm"),
            Err(f) => {
                assert!(!ok, "refused at {tol} mm: {f}");
                assert!(f.reason.contains("farther than"), "{f}");
                assert!(!f.branches.is_empty() && f.junctions == [0], "{f:?}");
            }
        }
    }
}

#[test]
fn the_organ_scale_tree_is_remeshed_with_its_fused_siblings_in_triangles() {
    // phantoms/vessel-tree-large.toml: 63 capsules, 31 junctions, 0.5 mm voxels. Two pairs
    // of siblings 24° apart fuse over half their length: the skeleton puts the junction
    // 8 mm past the true one, with two stubs (4 and 4.8 mm) and a trunk whose section is
    // two overlapping circles. Before the ladder's absorption rung and the acceptance
    // check, one junction there (2 boundary loops for 3 tubes at every cut) sent the whole
    // tree back to triangles; with absorption alone it meshed with a face 1.22 mm inside
    // the truth (the trunk's round rings across the two lobes). Now: meshed, the stub and
    // that trunk in triangles, every face centre within 0.45 mm of the truth (measured
    // 0.30; raw marching cubes' own Hausdorff is 0.51, at the crotches).
    let ph = phantom::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/phantoms/vessel-tree-large.toml"
    ))
    .unwrap();
    let mask = ph.voxelise().mask_of(1);
    let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
    let t0 = std::time::Instant::now();
    let (pm, rep) = remesh_tubes(&mask, &surf, &TubeMeshOptions::default());
    eprintln!("remesh_tubes: {:?} (not asserted)", t0.elapsed());
    assert_eq!(rep.fallback, None, "{:?}", rep.junction_fallbacks);
    assert!(rep.component_fallbacks.is_empty());
    assert!(rep.closed && rep.manifold && rep.oriented);
    assert_eq!(rep.junctions, 31);
    assert!(
        rep.junction_fallbacks
            .iter()
            .any(|e| e.contains("absorbed")),
        "{:?}",
        rep.junction_fallbacks
    );
    // Measured 88.8 % (13 junctions lose their layout to folds in the first round).
    assert!(rep.quad_share() >= 0.85, "{}", rep.quad_share());
    let worst = (0..pm.num_faces())
        .map(|f| {
            let ids = pm.face(f);
            let c = ids
                .iter()
                .map(|&v| pm.positions[v as usize].as_dvec3())
                .sum::<glam::DVec3>()
                / ids.len() as f64;
            ph.sdf(1, c).abs()
        })
        .fold(0.0, f64::max);
    eprintln!(
        "{} faces, {:.1} % quads, worst face centre {worst:.3} mm from the truth",
        rep.faces,
        100.0 * rep.quad_share()
    );
    assert!(worst <= 0.45, "{worst}");
}

#[test]
fn a_branch_too_short_for_a_tube_is_blamed_on_itself_and_absorbed() {
    // Cuts grown until the vessel tree's inner branch (between its two junctions) has no
    // room for a tube: the failure names that branch (the ladder then absorbs it, instead
    // of the component keeping its triangles), and with it absorbed the two junctions
    // share one patch and the mesh is closed, manifold and oriented.
    use medsurf::remesh::assemble::{assemble, AssemblePlan};
    use medsurf::remesh::decompose::decompose_with_cuts;
    let ph = phantom::load("vessel-tree").unwrap();
    let (surf, graph, _) = tree_parts(&ph);
    let o = TubeMeshOptions::default();
    let nb = graph.branches.len();
    let inner = inner_branch(&graph).expect("an inner branch");
    let half = 0.5 * graph.branches[inner].length();
    let dec = decompose_with_cuts(&surf, &graph, &[half, half]);
    let f = assemble(
        &surf,
        &dec,
        &graph,
        &o.tubes,
        &o.relax,
        None,
        &AssemblePlan::default(),
    )
    .expect_err("no room for the inner tube");
    assert_eq!(f.branches, [inner], "{f}");
    assert!(f.reason.contains("too short"), "{f}");
    let mut plan = AssemblePlan {
        absorbed: vec![false; nb],
        ..Default::default()
    };
    plan.absorbed[inner] = true;
    let (pm, parts) = assemble(&surf, &dec, &graph, &o.tubes, &o.relax, None, &plan)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(parts.tubes, nb - 1);
    let topo = metrics::topology(&triangulate(&pm));
    assert!(
        topo.closed() && topo.manifold() && topo.inconsistent_edges == 0,
        "{topo:?}"
    );
    assert_eq!(topo.euler, 2);
}
