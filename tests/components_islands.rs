//! The `islands` phantom: `largest` removes exactly the islands, `min=` by volume, `N`,
//! 6/18/26 on the diagonal contacts, per-label filtering, thread-count determinism, and
//! mesh components.
use medsurf::components::*;
use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::phantom::{self, Phantom};
use medsurf::volume::Volume;

fn islands() -> Phantom {
    phantom::load("islands").unwrap()
}

/// Mask of label 1 painted by the shapes with the given indices only.
fn mask_of_shapes(ph: &Phantom, which: &[usize]) -> Volume<u8> {
    let mut p = ph.clone();
    p.shapes = which.iter().map(|&i| ph.shapes[i].clone()).collect();
    p.voxelise().mask_of(1)
}

fn count(m: &Volume<u8>) -> u64 {
    m.as_fortran_slice().iter().filter(|&&v| v != 0).count() as u64
}

fn opts(c: Connectivity, keep: KeepRule) -> ComponentOptions {
    ComponentOptions {
        connectivity: c,
        keep,
    }
}

/// Shape indices of label 1: 0 main box, 1..=5 spheres r 4, 3, 2.5, 2, 1.5, 6 edge block,
/// 7 corner block.
const MAIN: usize = 0;
const EDGE: usize = 6;
const CORNER: usize = 7;

#[test]
fn largest_removes_exactly_the_islands() {
    let ph = islands();
    let mask = ph.voxelise().mask_of(1);
    let main = mask_of_shapes(&ph, &[MAIN]);
    assert_eq!(count(&main), 31 * 25 * 21);
    let edge = count(&mask_of_shapes(&ph, &[EDGE]));
    let corner = count(&mask_of_shapes(&ph, &[CORNER]));
    assert_eq!((edge, corner), (12, 8));
    // 6: the main body alone survives, voxel for voxel.
    let (out, r) = filter_mask(&mask, &opts(Connectivity::Six, KeepRule::Largest));
    assert_eq!(out.as_fortran_slice(), main.as_fortran_slice());
    assert_eq!(r.num_components(), 8);
    assert_eq!(r.kept_count, count(&main));
    assert_eq!(r.kept_count + r.dropped_count, count(&mask));
    let mut dropped: Vec<u64> = r.dropped.iter().map(|c| c.count).collect();
    let mut want: Vec<u64> = (1..=7).map(|s| count(&mask_of_shapes(&ph, &[s]))).collect();
    want.sort_by(|a, b| b.cmp(a));
    dropped.sort_by(|a, b| b.cmp(a));
    assert_eq!(dropped, want);
    // The report is sorted largest first.
    assert!(r.dropped.windows(2).all(|w| w[0].count >= w[1].count));
    eprintln!("{}", serde_json::to_string(&r).unwrap());
    // 18: the edge block joins the main body; 26: the corner block too.
    let (out, r) = filter_mask(&mask, &opts(Connectivity::Eighteen, KeepRule::Largest));
    assert_eq!(r.num_components(), 7);
    assert_eq!(
        out.as_fortran_slice(),
        mask_of_shapes(&ph, &[MAIN, EDGE]).as_fortran_slice()
    );
    let (out, r) = filter_mask(&mask, &opts(Connectivity::TwentySix, KeepRule::Largest));
    assert_eq!(r.num_components(), 6);
    assert_eq!(
        out.as_fortran_slice(),
        mask_of_shapes(&ph, &[MAIN, EDGE, CORNER]).as_fortran_slice()
    );
}

#[test]
fn min_volume_and_n() {
    let ph = islands();
    let mask = ph.voxelise().mask_of(1);
    let sizes: Vec<u64> = (0..=7).map(|s| count(&mask_of_shapes(&ph, &[s]))).collect();
    eprintln!("shape voxel counts {sizes:?}");
    for thr in [0.0, 10.0, 19.0, 20.0, 50.0, 100.0, 200.0, 1e4, 1e6] {
        let (out, r) = filter_mask(&mask, &opts(Connectivity::Six, KeepRule::MinVolume(thr)));
        let keep: Vec<usize> = (0..=7).filter(|&s| sizes[s] as f64 >= thr).collect();
        assert_eq!(r.kept.len(), keep.len(), "min={thr}");
        assert_eq!(
            out.as_fortran_slice(),
            mask_of_shapes(&ph, &keep).as_fortran_slice(),
            "min={thr}"
        );
        assert!(r.kept.iter().all(|c| c.volume_mm3 >= thr));
        assert!(r.dropped.iter().all(|c| c.volume_mm3 < thr));
    }
    let mut order: Vec<usize> = (0..=7).collect();
    order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]));
    for n in 1..=9 {
        let (out, r) = filter_mask(&mask, &opts(Connectivity::Six, KeepRule::N(n)));
        let mut keep: Vec<usize> = order[..n.min(8)].to_vec();
        keep.sort();
        assert_eq!(r.kept.len(), n.min(8));
        assert_eq!(
            out.as_fortran_slice(),
            mask_of_shapes(&ph, &keep).as_fortran_slice(),
            "N={n}"
        );
    }
}

#[test]
fn per_label_filtering() {
    let ph = islands();
    let mut lm = ph.voxelise();
    let before = lm.label_counts();
    let reports = filter_labels(&mut lm, &opts(Connectivity::Six, KeepRule::Largest));
    assert_eq!(reports.iter().map(|r| r.0).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(reports[0].1.dropped.len(), 7);
    assert_eq!(reports[1].1.dropped.len(), 1);
    assert_eq!(reports[1].1.dropped[0].count, 19); // r 1.5 at a voxel centre: 1 + 6 + 12
    let after = lm.label_counts();
    for ((l, b), (l2, a)) in before.iter().zip(&after) {
        let r = &reports[*l as usize - 1].1;
        assert_eq!(l, l2);
        assert_eq!(*a as u64, r.kept_count);
        assert_eq!(*b as u64, r.kept_count + r.dropped_count);
    }
    assert_eq!(
        lm.mask_of(1).as_fortran_slice(),
        mask_of_shapes(&ph, &[MAIN]).as_fortran_slice()
    );
}

#[test]
fn identical_for_any_thread_count() {
    let ph = phantom::load("blobs-256").unwrap();
    let lm = ph.voxelise();
    let mut mask = Volume::from_fortran_vec(lm.volume.grid, vec![0u8; lm.volume.grid.len()]);
    for (d, &l) in mask
        .data
        .as_slice_memory_order_mut()
        .unwrap()
        .iter_mut()
        .zip(lm.volume.as_fortran_slice())
    {
        *d = (l > 0) as u8;
    }
    for c in [
        Connectivity::Six,
        Connectivity::Eighteen,
        Connectivity::TwentySix,
    ] {
        let run = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| label_components(&mask, c))
        };
        let (a, b, d) = (run(1), run(2), run(3));
        eprintln!("blobs-256 {c:?}: {} components", a.sizes.len());
        assert!(a.sizes.len() > 10);
        assert_eq!(a.sizes, b.sizes);
        assert_eq!(a.sizes, d.sizes);
        assert_eq!(a.labels.as_fortran_slice(), b.labels.as_fortran_slice());
        assert_eq!(a.labels.as_fortran_slice(), d.labels.as_fortran_slice());
        assert_eq!(
            a.sizes.iter().sum::<u64>(),
            count(&mask),
            "every voxel labelled"
        );
    }
}

#[test]
fn mesh_components_of_two_spheres() {
    let ph = phantom::load("two-spheres").unwrap();
    let lm = ph.voxelise();
    let mut mask = lm.mask_of(1);
    let m2 = lm.mask_of(2);
    for (d, &s) in mask
        .data
        .as_slice_memory_order_mut()
        .unwrap()
        .iter_mut()
        .zip(m2.as_fortran_slice())
    {
        *d |= s;
    }
    let mesh = cuberille(&mask, &CuberilleOptions::default());
    let comp = mesh_components(&mesh);
    assert_eq!(comp.len(), mesh.num_faces());
    assert_eq!(comp.iter().max(), Some(&1));
    assert_eq!(comp[0], 0);
    let (big, r) = filter_mesh(&mesh, &KeepRule::Largest);
    assert_eq!(
        (r.kept.len(), r.dropped.len(), r.unit.as_str()),
        (1, 1, "faces")
    );
    let vv = ph.grid.voxel_volume();
    let n1 = lm
        .mask_of(1)
        .as_fortran_slice()
        .iter()
        .filter(|&&v| v != 0)
        .count() as f64;
    let n2 = m2.as_fortran_slice().iter().filter(|&&v| v != 0).count() as f64;
    assert!((r.kept[0].volume_mm3 - n1 * vv).abs() < 1e-3 * n1 * vv);
    assert!((r.dropped[0].volume_mm3 - n2 * vv).abs() < 1e-3 * n2 * vv);
    let solo = cuberille(&lm.mask_of(1), &CuberilleOptions::default());
    assert_eq!(big.num_faces(), solo.num_faces());
    assert_eq!(big.num_vertices(), solo.num_vertices());
    assert!((medsurf::metrics::enclosed_volume(&big) - n1 * vv).abs() < 1e-3 * n1 * vv);
    let t = medsurf::metrics::topology(&big);
    assert!(t.closed() && t.manifold() && t.components == 1);
    // N(2) keeps everything; min= between the two volumes keeps the big one.
    let (all, r) = filter_mesh(&mesh, &KeepRule::N(2));
    assert_eq!((all.num_faces(), r.dropped.len()), (mesh.num_faces(), 0));
    let (_, r) = filter_mesh(&mesh, &KeepRule::MinVolume(0.5 * (n1 + n2) * vv));
    assert_eq!((r.kept.len(), r.kept_count), (1, solo.num_faces() as u64));
}

#[test]
fn mesh_components_join_through_vertices_and_keep_attributes() {
    use glam::Vec3;
    use medsurf::mesh::{Attribute, Mesh};
    // Two triangles sharing only vertex 0, plus a separate triangle.
    let mut m = Mesh {
        positions: vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            -Vec3::X,
            -Vec3::Y,
            Vec3::splat(5.0),
            Vec3::new(6.0, 5.0, 5.0),
            Vec3::new(5.0, 6.0, 5.0),
        ],
        triangles: vec![[5, 6, 7], [0, 1, 2], [0, 3, 4]],
        ..Default::default()
    };
    m.set_cell_data("id", Attribute::I32(vec![10, 11, 12]));
    m.set_point_data("w", Attribute::F32((0..8).map(|x| x as f32).collect()));
    assert_eq!(mesh_components(&m), vec![0, 1, 1]);
    let (out, r) = filter_mesh(&m, &KeepRule::N(1));
    // Open components: |volume| is 0 for both flat pieces; ties by face count, then id.
    assert_eq!(r.kept[0].id, 2);
    assert_eq!(out.num_faces(), 2);
    assert_eq!(out.num_vertices(), 5);
    assert_eq!(out.cell_data[0].1, Attribute::I32(vec![11, 12]));
    assert_eq!(
        out.point_data[0].1,
        Attribute::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0])
    );
}
