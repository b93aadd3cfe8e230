//! Decimation inside the pipeline: the pipeline's decimated surface is the library call's
//! (same options, same input mesh, same faces and positions, bit for bit), so the two
//! routes cannot drift apart; and the report's distance to the extracted surface, which
//! the pipeline now measures through the collapse map, is the brute-force vertex-sampled
//! Hausdorff distance.

use medsurf::decimate::{decimate_qem, decimate_qem_mapped, QemDriver, QemOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::Mesh;
use medsurf::metrics::{decimation_hausdorff, distance_points_to_mesh};
use medsurf::phantom;
use medsurf::pipeline::{self, RunOptions, SmoothChoice, Timings};

/// The pipeline's surfaces after extraction, and after `post_process` with `opts`.
fn pipeline_case(source: &str, opts: &RunOptions) -> (Vec<Mesh>, pipeline::Extracted) {
    let input = pipeline::load_input(source, None).unwrap();
    let mut t = Timings::default();
    let mut ex = pipeline::extract_all(&input, opts, &mut t).unwrap();
    let before = ex.surfaces.iter().map(|s| s.mesh.clone()).collect();
    pipeline::post_process(&mut ex, input.image.grid(), opts, &mut t).unwrap();
    (before, ex)
}

fn assert_same_mesh(a: &Mesh, b: &Mesh, what: &str) {
    assert_eq!(a.triangles, b.triangles, "{what}: faces differ");
    assert_eq!(a.positions, b.positions, "{what}: positions differ");
}

/// Brute force: every vertex of each mesh queried against an index of the other.
fn vertex_hausdorff_brute(a: &Mesh, b: &Mesh) -> f64 {
    let pts = |m: &Mesh| m.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
    let x = distance_points_to_mesh(&pts(a), b).max;
    let y = distance_points_to_mesh(&pts(b), a).max;
    x.max(y)
}

#[test]
fn pipeline_decimation_equals_the_library_call() {
    // Raw extraction, single run, region-parallel (forced into 2 048-face regions) and
    // the pass driver at the same threshold; the report's measure is checked against
    // brute force on the way.
    for (region_faces, driver) in [
        (None, QemDriver::Heap),
        (Some(2048), QemDriver::Heap),
        (Some(2048), QemDriver::Passes),
    ] {
        let opts = RunOptions {
            decimate: Some(0.9),
            qem_region_faces: region_faces,
            qem_driver: driver,
            ..Default::default()
        };
        let (before, ex) = pipeline_case("phantom:sphere", &opts);
        let lib = QemOptions {
            reduction: 0.9,
            region_faces: region_faces.unwrap_or(QemOptions::default().region_faces),
            driver,
            ..Default::default()
        };
        let (want, _) = decimate_qem(&before[0], &lib);
        let s = &ex.surfaces[0];
        assert_same_mesh(
            &s.mesh,
            &want,
            &format!("regions {region_faces:?}, {driver:?}"),
        );
        let h = s.hausdorff_to_extracted_mm.unwrap();
        let brute = vertex_hausdorff_brute(&before[0], &s.mesh);
        assert!(
            (h - brute).abs() <= 1e-9 * brute.max(1.0),
            "measure {h} vs brute force {brute}"
        );
    }
    // After smoothing (the pipeline then turns the chord balancing on and, the smoothing
    // being voxel-consistent, the voxel-lattice check): the library call on the
    // pipeline's smoothed surface with both gives the same mesh.
    let smooth_only = RunOptions {
        smooth: SmoothChoice::Sinc,
        ..Default::default()
    };
    let (_, smoothed) = pipeline_case("phantom:vessel-tree", &smooth_only);
    let both = RunOptions {
        decimate: Some(0.9),
        ..smooth_only
    };
    let (_, ex) = pipeline_case("phantom:vessel-tree", &both);
    assert!(both.voxel_consistency);
    let grid = *pipeline::load_input("phantom:vessel-tree", None)
        .unwrap()
        .image
        .grid();
    let lib = QemOptions {
        reduction: 0.9,
        balance: true,
        voxel_lattice: Some(medsurf::metrics::voxel::Lattice::new(&grid)),
        ..Default::default()
    };
    let (want, st) = decimate_qem(&smoothed.surfaces[0].mesh, &lib);
    assert!(st.balance.moved > 0, "{st:?}");
    assert_same_mesh(&ex.surfaces[0].mesh, &want, "smoothed + balanced");
}

/// The maximum found where the bounds must be refined: a vertex of the decimation pushed
/// off the input (the `b → a` side; also with an unused input vertex mapped onto it), a
/// vertex of the input pushed off the decimation (the `a → b` side), and a map that
/// places only every other vertex.
#[test]
fn decimation_hausdorff_finds_a_vertex_pushed_off_either_surface() {
    let lm = phantom::load("vessel-tree").unwrap().voxelise();
    let label = lm.label_counts()[0].0;
    let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
    let (d, _, map) = decimate_qem_mapped(&m, &QemOptions::default());
    let check = |a: &Mesh, b: &Mesh, map: &[u32], what: &str| {
        let brute = vertex_hausdorff_brute(a, b);
        let got = decimation_hausdorff(a, b, map);
        assert!(
            (got - brute).abs() <= 1e-9 * brute.max(1.0),
            "{what}: {got} vs brute force {brute}"
        );
        brute
    };
    let base = check(&m, &d, &map, "as decimated");
    // Pushed along its normal, by less than the tree's thinnest radius (1.2 mm) beyond
    // the base maximum, so no other part of the surface comes nearer.
    let push = |mesh: &Mesh, v: usize, by: f32| {
        let mut n = glam::Vec3::ZERO;
        for t in mesh.triangles.iter().filter(|t| t.contains(&(v as u32))) {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            n += (b - a).cross(c - a);
        }
        let mut out = mesh.clone();
        out.positions[v] += n.normalize() * by;
        out
    };
    let by = base as f32 + 0.8;
    let off = push(&d, d.num_vertices() / 2, by);
    let h = check(&m, &off, &map, "decimation vertex pushed off");
    assert!(
        h > base + 0.5,
        "the pushed vertex sets the maximum: {h} vs {base}"
    );
    // A vertex of the input no face uses, sitting on the pushed vertex and mapped to it:
    // not a point of the input surface, so it must not bound the pushed vertex's
    // distance to it (the maximum stays the pushed vertex's).
    let mut lone = m.clone();
    lone.positions.push(off.positions[d.num_vertices() / 2]);
    let mut lone_map = map.clone();
    lone_map.push((d.num_vertices() / 2) as u32);
    let hl = check(
        &lone,
        &off,
        &lone_map,
        "an unused input vertex on the pushed one",
    );
    assert_eq!(hl, h);
    let off = push(&m, m.num_vertices() / 3, by);
    let h = check(&off, &d, &map, "input vertex pushed off");
    assert!(
        h > base + 0.5,
        "the pushed vertex sets the maximum: {h} vs {base}"
    );
    let half: Vec<u32> = map
        .iter()
        .enumerate()
        .map(|(v, &w)| if v % 2 == 0 { w } else { u32::MAX })
        .collect();
    check(&m, &d, &half, "every other vertex placed");
}

#[test]
fn decimation_hausdorff_is_the_brute_force_value_whatever_the_map() {
    let lm = phantom::load("vessel-tree").unwrap().voxelise();
    let label = lm.label_counts()[0].0;
    let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
    for region_faces in [0, 2048] {
        let o = QemOptions {
            region_faces,
            ..Default::default()
        };
        let (d, _, map) = decimate_qem_mapped(&m, &o);
        assert_eq!(map.len(), m.num_vertices());
        assert!(map.iter().all(|&w| (w as usize) < d.num_vertices()));
        let brute = vertex_hausdorff_brute(&m, &d);
        let got = decimation_hausdorff(&m, &d, &map);
        assert!(
            (got - brute).abs() <= 1e-9 * brute.max(1.0),
            "regions {region_faces}: {got} vs brute force {brute}"
        );
        // The map only speeds the search up: a wrong or missing one gives the same value.
        let wrong: Vec<u32> = (0..map.len() as u32)
            .map(|v| (v * 7919) % d.num_vertices() as u32)
            .collect();
        let got = decimation_hausdorff(&m, &d, &wrong);
        assert!(
            (got - brute).abs() <= 1e-9 * brute.max(1.0),
            "wrong map: {got}"
        );
        let none = vec![u32::MAX; map.len()];
        let got = decimation_hausdorff(&m, &d, &none);
        assert!(
            (got - brute).abs() <= 1e-9 * brute.max(1.0),
            "no map: {got}"
        );
    }
}
