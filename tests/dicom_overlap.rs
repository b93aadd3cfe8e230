//! Overlapping DICOM SEG segments: kept apart, extracted one mask each, names kept in the
//! `.vtm` blocks and the report.

use glam::DVec3;
use medsurf::io::dicom::{self, SegWriteOptions};
use medsurf::io::vtk;
use medsurf::metrics;
use medsurf::pipeline::{self, RunOptions};
use medsurf::volume::{Grid, LabelInfo, Volume};

const R: f64 = 10.0;

fn ball(g: Grid, c: DVec3) -> Volume<u8> {
    let [nx, ny, nz] = g.dims;
    let mut v = Vec::with_capacity(g.len());
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let w = g.to_world(DVec3::new(i as f64, j as f64, k as f64));
                v.push(u8::from((w - c).length() <= R));
            }
        }
    }
    Volume::from_fortran_vec(g, v)
}

#[test]
fn two_overlapping_balls_give_two_closed_surfaces_of_the_right_volume() {
    let g = Grid::new(
        [44, 30, 30],
        [1.0, 1.0, 1.0],
        DVec3::new(-21.5, -14.5, -14.5),
    );
    // Centres 12 mm apart: the balls share a lens of 2·π(2R − d)²(4R + d)/12 mm³.
    let (ca, cb) = (DVec3::new(-6.1, 0.3, -0.2), DVec3::new(5.9, 0.3, -0.2));
    let (a, b) = (ball(g, ca), ball(g, cb));
    let shared = a
        .as_fortran_slice()
        .iter()
        .zip(b.as_fortran_slice())
        .filter(|(x, y)| **x != 0 && **y != 0)
        .count();
    assert!(shared > 100, "the balls must overlap ({shared} voxels)");
    let info = |name: &str, c: [f32; 3]| LabelInfo {
        value: 0,
        name: name.into(),
        color: Some(c),
    };
    let dir = tempfile::tempdir().unwrap();
    let seg = dir.path().join("seg.dcm");
    dicom::write_seg_masks(
        &seg,
        &[
            (info("left ball", [0.9, 0.2, 0.2]), &a),
            (info("right ball", [0.2, 0.3, 0.9]), &b),
        ],
        &SegWriteOptions::default(),
    )
    .unwrap();

    let out = dir.path().join("balls.vtm");
    let opts = RunOptions::default(); // raw marching cubes
    let rep = pipeline::run(seg.to_str().unwrap(), Some(&out), None, &opts).unwrap();
    assert_eq!(rep.surfaces.len(), 2);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * R.powi(3);
    for (s, (name, mask, c)) in rep
        .surfaces
        .iter()
        .zip([("left ball", &a, ca), ("right ball", &b, cb)])
    {
        assert_eq!(s.name, name);
        assert!(s.closed && s.manifold, "{name}: {:?}", s.topology);
        assert_eq!(s.euler, 2, "{name}");
        // Each surface holds all its own voxels (nothing overwritten by the other).
        let n = mask.as_fortran_slice().iter().filter(|&&v| v != 0).count();
        assert_eq!(s.voxel_count, n, "{name}");
        // Binary-mask MC on r = 10 voxels: measured −0.25 % for both balls; bound 1.5 %
        // (a 0.05 mm radius bias alone gives 1.5 %).
        let rel = (s.volume_mm3 - exact) / exact;
        eprintln!(
            "{name}: MC volume {:.2} mm³, exact {exact:.2}, rel {rel:+.5}",
            s.volume_mm3
        );
        assert!(
            rel.abs() < 0.015,
            "{name}: volume {} vs {exact} ({rel:+.4})",
            s.volume_mm3
        );
        // The block file carries the name and holds a surface centred on its ball.
        let file = s.file.as_deref().unwrap();
        assert!(
            file.contains(&name.replace(' ', "_")) || file.contains(name),
            "{file}"
        );
        let m = vtk::read_mesh(std::path::Path::new(file)).unwrap();
        assert!((metrics::enclosed_volume(&m) - s.volume_mm3).abs() < 1e-3 * exact);
        let centroid = m
            .positions
            .iter()
            .map(|p| p.as_dvec3())
            .fold(DVec3::ZERO, |a, p| a + p)
            / m.positions.len() as f64;
        assert!(
            (centroid - c).length() < 0.2,
            "{name}: centroid {centroid} vs {c}"
        );
    }
    // Names and colours travel with the input details (segments) into the report.
    let segs = rep.input_details["segments"].as_array().unwrap();
    assert_eq!(segs[0]["label"], "left ball");
    assert!(segs[1]["color"].is_array());
    let warn = rep.input_details["warnings"].as_array().unwrap();
    assert!(warn.iter().any(|w| w.as_str().unwrap().contains("overlap")));
    // The plain reader still refuses to merge them into one label map.
    let e = dicom::read(&seg, &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("overlap") && e.contains(&format!("{shared} voxels")),
        "{e}"
    );
}
