//! Property tests on random small masks: voxel conservation, every component connected
//! (BFS), components maximal (no two differently labelled voxels adjacent), ids ordered by
//! first voxel, and agreement with a plain BFS labelling.
use glam::DVec3;
use medsurf::components::*;
use medsurf::volume::{Grid, Volume};
use proptest::prelude::*;
use std::collections::VecDeque;

fn offsets(c: Connectivity) -> Vec<[i64; 3]> {
    let mut v = vec![];
    for dk in -1..=1 {
        for dj in -1..=1 {
            for di in -1..=1 {
                if c.is_neighbour([di, dj, dk]) {
                    v.push([di, dj, dk]);
                }
            }
        }
    }
    assert_eq!(v.len(), c.count());
    v
}

/// Reference: BFS from every unlabelled inside voxel in Fortran order.
fn bfs_labels(m: &Volume<u8>, c: Connectivity) -> Vec<u32> {
    let [nx, ny, nz] = m.dims();
    let d = m.as_fortran_slice();
    let offs = offsets(c);
    let mut lab = vec![0u32; d.len()];
    let mut next = 0;
    for start in 0..d.len() {
        if d[start] == 0 || lab[start] != 0 {
            continue;
        }
        next += 1;
        lab[start] = next;
        let mut q = VecDeque::from([start]);
        while let Some(v) = q.pop_front() {
            let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
            for o in &offs {
                let (a, b, cc) = (i as i64 + o[0], j as i64 + o[1], k as i64 + o[2]);
                if a < 0 || b < 0 || cc < 0 || a >= nx as i64 || b >= ny as i64 || cc >= nz as i64 {
                    continue;
                }
                let w = a as usize + nx * (b as usize + ny * cc as usize);
                if d[w] != 0 && lab[w] == 0 {
                    lab[w] = next;
                    q.push_back(w);
                }
            }
        }
    }
    lab
}

fn conn() -> impl Strategy<Value = Connectivity> {
    prop_oneof![
        Just(Connectivity::Six),
        Just(Connectivity::Eighteen),
        Just(Connectivity::TwentySix)
    ]
}

fn masks() -> impl Strategy<Value = Volume<u8>> {
    (1usize..21, 1usize..8, 1usize..12, 0.05f64..0.7).prop_flat_map(|(nx, ny, nz, p)| {
        proptest::collection::vec(proptest::bool::weighted(p), nx * ny * nz).prop_map(move |b| {
            Volume::from_fortran_vec(
                Grid::new([nx, ny, nz], [0.7, 1.1, 2.0], DVec3::ZERO),
                b.into_iter().map(|x| x as u8 * 3).collect(),
            )
        })
    })
}

fn keep() -> impl Strategy<Value = KeepRule> {
    prop_oneof![
        Just(KeepRule::All),
        Just(KeepRule::Largest),
        (1usize..5).prop_map(KeepRule::N),
        (0.0f64..20.0).prop_map(KeepRule::MinVolume)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn labelling_is_the_bfs_partition(m in masks(), c in conn(), threads in 1usize..4) {
        let cl = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
            .install(|| label_components(&m, c));
        let lab = cl.labels.as_fortran_slice();
        let d = m.as_fortran_slice();
        // Inside voxels labelled, outside 0.
        for (l, v) in lab.iter().zip(d) {
            prop_assert_eq!(*l != 0, *v != 0);
        }
        // Same partition and numbering as BFS in Fortran order: connected (BFS reaches
        // exactly the component), maximal (BFS never crosses into another label), ids by
        // first voxel.
        let r = bfs_labels(&m, c);
        prop_assert_eq!(lab, r.as_slice());
        // Sizes.
        let mut sizes = vec![0u64; cl.sizes.len()];
        for &l in lab { if l != 0 { sizes[l as usize - 1] += 1; } }
        prop_assert_eq!(&sizes, &cl.sizes);
        // Maximality checked directly: no two adjacent inside voxels differ.
        let [nx, ny, nz] = m.dims();
        for k in 0..nz { for j in 0..ny { for i in 0..nx {
            let a = cl.labels.data[[i, j, k]];
            if a == 0 { continue; }
            for o in offsets(c) {
                let (x, y, z) = (i as i64 + o[0], j as i64 + o[1], k as i64 + o[2]);
                if x < 0 || y < 0 || z < 0 || x >= nx as i64 || y >= ny as i64 || z >= nz as i64 { continue; }
                let b = cl.labels.data[[x as usize, y as usize, z as usize]];
                prop_assert!(b == 0 || b == a);
            }
        }}}
    }

    #[test]
    fn filter_conserves_voxels(m in masks(), c in conn(), k in keep()) {
        let opts = ComponentOptions { connectivity: c, keep: k };
        let (out, r) = filter_mask(&m, &opts);
        let total = m.as_fortran_slice().iter().filter(|&&v| v != 0).count() as u64;
        let kept = out.as_fortran_slice().iter().filter(|&&v| v != 0).count() as u64;
        prop_assert_eq!(r.kept_count + r.dropped_count, total);
        prop_assert_eq!(r.kept_count, kept);
        prop_assert_eq!(r.kept.iter().map(|c| c.count).sum::<u64>(), r.kept_count);
        prop_assert!(out.as_fortran_slice().iter().zip(m.as_fortran_slice()).all(|(o, i)| *o <= (*i != 0) as u8));
        let vv = m.grid.voxel_volume();
        for ci in r.kept.iter().chain(&r.dropped) {
            prop_assert!((ci.volume_mm3 - ci.count as f64 * vv).abs() < 1e-9);
        }
        prop_assert!(r.kept.windows(2).all(|w| w[0].count >= w[1].count));
        prop_assert!(r.dropped.windows(2).all(|w| w[0].count >= w[1].count));
        match k {
            KeepRule::All => prop_assert!(r.dropped.is_empty()),
            KeepRule::Largest => prop_assert!(r.kept.len() <= 1),
            KeepRule::N(n) => prop_assert_eq!(r.kept.len(), n.min(r.num_components())),
            KeepRule::MinVolume(v) => {
                prop_assert!(r.kept.iter().all(|c| c.volume_mm3 >= v));
                prop_assert!(r.dropped.iter().all(|c| c.volume_mm3 < v));
            }
        }
        if let (Some(d), Some(kk)) = (r.dropped.first(), r.kept.last()) {
            prop_assert!(d.count <= kk.count);
        }
        // The kept components are unchanged by a second filtering with All.
        let (again, r2) = filter_mask(&out, &ComponentOptions { connectivity: c, keep: KeepRule::All });
        prop_assert_eq!(again.as_fortran_slice(), out.as_fortran_slice());
        prop_assert_eq!(r2.kept.len(), r.kept.len());
    }
}
