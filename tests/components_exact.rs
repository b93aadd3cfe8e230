//! Tiny exact cases of the connected-component labelling and the keep rules.
use glam::DVec3;
use medsurf::components::*;
use medsurf::volume::{Grid, Volume};

fn mask(dims: [usize; 3], spacing: [f64; 3], on: &[[usize; 3]]) -> Volume<u8> {
    let mut m = Volume::zeros(Grid::new(dims, spacing, DVec3::ZERO));
    for &[i, j, k] in on {
        m.data[[i, j, k]] = 1;
    }
    m
}

fn ncomp(m: &Volume<u8>, c: Connectivity) -> usize {
    label_components(m, c).sizes.len()
}

const ALL: [Connectivity; 3] = [
    Connectivity::Six,
    Connectivity::Eighteen,
    Connectivity::TwentySix,
];

#[test]
fn face_edge_corner_neighbours() {
    // Face: one component everywhere.
    let m = mask([3, 3, 3], [1.0; 3], &[[0, 0, 0], [1, 0, 0]]);
    assert_eq!(ALL.map(|c| ncomp(&m, c)), [1, 1, 1]);
    // Edge-diagonal in each of the three planes: 2 at 6, 1 at 18 and 26.
    for b in [[1, 1, 0], [1, 0, 1], [0, 1, 1]] {
        let m = mask([3, 3, 3], [1.0; 3], &[[0, 0, 0], b]);
        assert_eq!(ALL.map(|c| ncomp(&m, c)), [2, 1, 1], "{b:?}");
    }
    // The other edge diagonals (reverse direction in the scan) too.
    for (a, b) in [
        ([1, 0, 0], [0, 1, 0]),
        ([1, 0, 0], [0, 0, 1]),
        ([0, 1, 0], [0, 0, 1]),
    ] {
        let m = mask([3, 3, 3], [1.0; 3], &[a, b]);
        assert_eq!(ALL.map(|c| ncomp(&m, c)), [2, 1, 1], "{a:?} {b:?}");
    }
    // Corner-diagonal, all four body diagonals: 1 only at 26.
    for (a, b) in [
        ([0, 0, 0], [1, 1, 1]),
        ([1, 0, 0], [0, 1, 1]),
        ([0, 1, 0], [1, 0, 1]),
        ([1, 1, 0], [0, 0, 1]),
    ] {
        let m = mask([2, 2, 2], [1.0; 3], &[a, b]);
        assert_eq!(ALL.map(|c| ncomp(&m, c)), [2, 2, 1], "{a:?} {b:?}");
    }
    // Two apart: never.
    let m = mask([3, 3, 3], [1.0; 3], &[[0, 0, 0], [2, 0, 0]]);
    assert_eq!(ALL.map(|c| ncomp(&m, c)), [2, 2, 2]);
}

#[test]
fn ids_follow_fortran_order_and_sizes() {
    // Component touching voxel index 0 last in k but first in flat order.
    let m = mask(
        [4, 3, 3],
        [1.0; 3],
        &[[3, 2, 2], [0, 0, 1], [1, 0, 1], [3, 0, 0], [3, 1, 0]],
    );
    let cl = label_components(&m, Connectivity::Six);
    assert_eq!(cl.sizes, vec![2, 2, 1]);
    assert_eq!(cl.labels.data[[3, 0, 0]], 1);
    assert_eq!(cl.labels.data[[3, 1, 0]], 1);
    assert_eq!(cl.labels.data[[0, 0, 1]], 2);
    assert_eq!(cl.labels.data[[3, 2, 2]], 3);
    assert_eq!(cl.labels.data[[0, 0, 0]], 0);
}

#[test]
fn u_shape_merges_late() {
    // A U whose arms meet only at the bottom row scanned last (union of two roots).
    let mut on = vec![];
    for j in 0..5 {
        on.push([0, j, 0]);
        on.push([4, j, 0]);
    }
    for i in 0..5 {
        on.push([i, 4, 0]);
    }
    let m = mask([5, 5, 1], [1.0; 3], &on);
    let cl = label_components(&m, Connectivity::Six);
    assert_eq!(cl.sizes, vec![13]);
}

#[test]
fn volumes_use_the_voxel_volume() {
    let on = [[0, 0, 0], [1, 0, 0], [3, 0, 0]];
    let m = mask([4, 1, 1], [0.5, 2.0, 3.0], &on);
    let (out, r) = filter_mask(
        &m,
        &ComponentOptions {
            keep: KeepRule::Largest,
            ..Default::default()
        },
    );
    assert_eq!(r.kept.len(), 1);
    assert_eq!(r.kept[0].count, 2);
    assert!((r.kept[0].volume_mm3 - 6.0).abs() < 1e-12);
    assert_eq!(r.dropped[0].count, 1);
    assert!((r.dropped_volume_mm3 - 3.0).abs() < 1e-12);
    assert_eq!(out.as_fortran_slice(), &[1, 1, 0, 0]);
    assert_eq!(r.unit, "voxels");
    assert_eq!(r.rule, "largest");
}

#[test]
fn ties_break_by_first_voxel() {
    // Three single voxels: Largest keeps the first in Fortran order; N(2) the first two.
    let m = mask([5, 1, 3], [1.0; 3], &[[4, 0, 2], [2, 0, 0], [0, 0, 1]]);
    let (_, r) = filter_mask(
        &m,
        &ComponentOptions {
            keep: KeepRule::Largest,
            ..Default::default()
        },
    );
    assert_eq!(r.kept.iter().map(|c| c.id).collect::<Vec<_>>(), [1]);
    let (out, r) = filter_mask(
        &m,
        &ComponentOptions {
            keep: KeepRule::N(2),
            ..Default::default()
        },
    );
    assert_eq!(r.kept.iter().map(|c| c.id).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(r.dropped.iter().map(|c| c.id).collect::<Vec<_>>(), [3]);
    assert_eq!(out.data[[2, 0, 0]], 1);
    assert_eq!(out.data[[0, 0, 1]], 1);
    assert_eq!(out.data[[4, 0, 2]], 0);
}

#[test]
fn keep_all_and_empty() {
    let m = mask([3, 3, 3], [1.0; 3], &[]);
    let (out, r) = filter_mask(&m, &ComponentOptions::default());
    assert_eq!(r.num_components(), 0);
    assert!(out.as_fortran_slice().iter().all(|&v| v == 0));
    let m = mask([3, 3, 3], [1.0; 3], &[[0, 0, 0], [2, 2, 2]]);
    let (out, r) = filter_mask(&m, &ComponentOptions::default());
    assert_eq!((r.kept.len(), r.dropped.len(), r.kept_count), (2, 0, 2));
    assert_eq!(out.as_fortran_slice(), m.as_fortran_slice());
}

#[test]
fn keep_rule_parses_cli_syntax() {
    assert_eq!("all".parse::<KeepRule>(), Ok(KeepRule::All));
    assert_eq!("Largest".parse::<KeepRule>(), Ok(KeepRule::Largest));
    assert_eq!(" 3 ".parse::<KeepRule>(), Ok(KeepRule::N(3)));
    assert_eq!("min=50".parse::<KeepRule>(), Ok(KeepRule::MinVolume(50.0)));
    assert_eq!("min=0.5".parse::<KeepRule>(), Ok(KeepRule::MinVolume(0.5)));
    assert_eq!(
        "min=1e3".parse::<KeepRule>(),
        Ok(KeepRule::MinVolume(1000.0))
    );
    for bad in [
        "", "0", "-1", "min=", "min=abc", "min=-5", "min=inf", "biggest", "2.5",
    ] {
        let e = bad.parse::<KeepRule>().unwrap_err().to_string();
        assert!(e.contains("--keep"), "{bad}: {e}");
    }
    assert!("0"
        .parse::<KeepRule>()
        .unwrap_err()
        .to_string()
        .contains(">= 1"));
    assert!("x"
        .parse::<KeepRule>()
        .unwrap_err()
        .to_string()
        .contains("min=MM3"));
    for r in [
        KeepRule::All,
        KeepRule::Largest,
        KeepRule::N(7),
        KeepRule::MinVolume(2.5),
    ] {
        assert_eq!(r.to_string().parse::<KeepRule>(), Ok(r));
    }
    assert_eq!("18".parse::<Connectivity>(), Ok(Connectivity::Eighteen));
    assert!("8".parse::<Connectivity>().is_err());
    assert_eq!(ComponentOptions::default().connectivity, Connectivity::Six);
    assert_eq!(ComponentOptions::default().keep, KeepRule::All);
}

#[test]
fn min_volume_is_inclusive() {
    let m = mask(
        [6, 1, 1],
        [1.0, 1.0, 2.0],
        &[[0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0]],
    );
    let (_, r) = filter_mask(
        &m,
        &ComponentOptions {
            keep: KeepRule::MinVolume(4.0),
            ..Default::default()
        },
    );
    assert_eq!((r.kept.len(), r.dropped.len()), (1, 2));
    assert_eq!(r.kept_count + r.dropped_count, 4);
}
