//! Enhanced multi-frame CT/MR: written by `write_enhanced` (frames shuffled, functional
//! groups shared or per frame), read back and compared with a classic single-frame
//! series of the same volume and with the NIfTI round trip; and the same refusals as a
//! classic series, per frame.

mod dicom_support;

use dicom_core::VR;
use dicom_dictionary_std::tags;
use dicom_support::*;
use glam::{DMat3, DVec3};
use medsurf::io::dicom::{self, DicomReadOptions, EnhancedWriteOptions, SeriesWriteOptions};
use medsurf::io::{nifti, Image};
use medsurf::volume::{Grid, Volume};
use std::path::Path;

fn scalar(img: Image) -> Volume<f32> {
    match img {
        Image::Scalar(v) => v,
        Image::Labels(_) => panic!("expected a scalar image"),
    }
}

fn hu(seed: u64) -> SeriesWriteOptions {
    SeriesWriteOptions {
        rescale_slope: 0.5,
        rescale_intercept: -1024.0,
        shuffle_seed: Some(seed),
        ..Default::default()
    }
}

fn enhanced(path: &Path, vol: &Volume<f32>, per_frame: bool) {
    let o = EnhancedWriteOptions {
        series: hu(11),
        per_frame_groups: per_frame,
    };
    dicom::write_enhanced(path, vol, &o).unwrap();
}

/// Origin, spacing and direction each within `tol`.
fn assert_same_grid(a: &Grid, b: &Grid, tol: f64) {
    assert_eq!(a.dims, b.dims);
    assert!(
        (a.origin - b.origin).abs().max_element() < tol,
        "{a:?} vs {b:?}"
    );
    for (x, y) in a.spacing.iter().zip(&b.spacing) {
        assert!((x - y).abs() < tol, "{a:?} vs {b:?}");
    }
    let (da, db) = (a.direction.to_cols_array(), b.direction.to_cols_array());
    for (x, y) in da.iter().zip(&db) {
        assert!((x - y).abs() < tol, "{a:?} vs {b:?}");
    }
}

#[test]
fn shuffled_enhanced_matches_the_classic_series_shared_and_per_frame_groups() {
    let vol = ramp(oblique_grid([9, 6, 7]));
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(&dir.path().join("classic"), &vol, &hu(5)).unwrap();
    let (classic, _) =
        dicom::read(&dir.path().join("classic"), &DicomReadOptions::default()).unwrap();
    let classic = scalar(classic);
    for per_frame in [false, true] {
        let f = dir.path().join(format!("enhanced_{per_frame}.dcm"));
        enhanced(&f, &vol, per_frame);
        let (img, info) = dicom::read(&f, &DicomReadOptions::default()).unwrap();
        let back = scalar(img);
        assert_eq!(info.kind, "enhanced");
        assert_eq!(info.frames, 7);
        assert_same_grid(&back.grid, &classic.grid, 1e-6);
        assert_same_grid(&back.grid, &vol.grid, 1e-6);
        assert!(max_world_err(&back.grid, &vol.grid) < 1e-6);
        assert_eq!(back.as_fortran_slice(), classic.as_fortran_slice());
        assert_eq!(back.as_fortran_slice(), vol.as_fortran_slice());
        assert!(info.spacing_source.contains("ImagePositionPatient"));
    }
}

#[test]
fn enhanced_matches_the_nifti_round_trip() {
    // A grid whose numbers are exact in float32 (NIfTI-1 stores its sform as float32),
    // with a flipped and permuted axis set so orientation handling is exercised.
    let g = Grid {
        dims: [6, 5, 4],
        spacing: [0.75, 1.25, 2.5],
        origin: DVec3::new(-100.25, 50.5, 300.125),
        direction: DMat3::from_cols(DVec3::NEG_Y, DVec3::Z, DVec3::NEG_X),
        slice_positions: None,
    };
    let vol = ramp(g);
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("e.dcm");
    enhanced(&f, &vol, false);
    let (img, _) = dicom::read(&f, &DicomReadOptions::default()).unwrap();
    let e = scalar(img);
    let n = dir.path().join("v.nii.gz");
    nifti::write_scalar(&n, &vol).unwrap();
    let (img, _) = nifti::read(&n).unwrap();
    let nv = scalar(img);
    assert_same_grid(&e.grid, &nv.grid, 1e-6);
    assert_eq!(e.as_fortran_slice(), nv.as_fortran_slice());
}

#[test]
fn per_frame_rescale_is_applied_per_frame() {
    let vol = ramp(oblique_grid([5, 4, 6]));
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("e.dcm");
    enhanced(&f, &vol, true);
    let (img, _) = dicom::read(&f, &DicomReadOptions::default()).unwrap();
    let before = scalar(img);
    // Stored frame 3 gets intercept -1014 instead of -1024: its slice rises by 10.
    let mut pos = None;
    edit_frame(&f, 2, |item| {
        set_in_seq(
            item,
            tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE,
            tags::RESCALE_INTERCEPT,
            VR::DS,
            "-1014",
        );
        pos = Some(frame_position(item));
    });
    let (img, _) = dicom::read(&f, &DicomReadOptions::default()).unwrap();
    let after = scalar(img);
    let g = after.grid;
    let k = (0..g.dims[2])
        .find(|&k| (g.to_world(DVec3::new(0.0, 0.0, k as f64)) - pos.unwrap()).length() < 1e-6)
        .expect("the edited frame's slice");
    let plane = g.dims[0] * g.dims[1];
    for (n, (a, b)) in before
        .as_fortran_slice()
        .iter()
        .zip(after.as_fortran_slice())
        .enumerate()
    {
        let want = if n / plane == k { a + 10.0 } else { *a };
        assert_eq!(*b, want, "voxel {n}");
    }
}

fn frame_position(item: &dicom_object::InMemDicomObject) -> DVec3 {
    let pp = &item
        .element(tags::PLANE_POSITION_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()[0];
    let v = pp
        .element(tags::IMAGE_POSITION_PATIENT)
        .unwrap()
        .to_multi_float64()
        .unwrap();
    DVec3::new(v[0], v[1], v[2])
}

/// A 6-slice enhanced file, frames in stored order 0..6 (no shuffle), on an axial grid.
fn plain(dir: &Path, per_frame: bool) -> std::path::PathBuf {
    let g = Grid::new([4, 3, 6], [0.8, 0.9, 2.0], DVec3::new(-100.0, 50.0, 300.0));
    let f = dir.join("e.dcm");
    let o = EnhancedWriteOptions {
        series: SeriesWriteOptions {
            rescale_slope: 0.5,
            rescale_intercept: -1024.0,
            ..Default::default()
        },
        per_frame_groups: per_frame,
    };
    dicom::write_enhanced(&f, &ramp(g), &o).unwrap();
    f
}

fn move_frame(f: &Path, frame: usize, ipp: [f64; 3]) {
    edit_frame(f, frame, |item| {
        set_in_seq(
            item,
            tags::PLANE_POSITION_SEQUENCE,
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds(&ipp),
        )
    });
}

fn err(f: &Path) -> String {
    dicom::read(f, &DicomReadOptions::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn duplicate_frame_position_is_refused_naming_both_frames() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), false);
    move_frame(&f, 4, [-100.0, 50.0, 304.0]); // onto frame 3
    let e = err(&f);
    assert!(e.contains("duplicate slice position"), "{e}");
    assert!(e.contains("frame 3") && e.contains("frame 5"), "{e}");
    assert!(e.contains("ImagePositionPatient (0020,0032)"), "{e}");
}

#[test]
fn gap_between_frames_is_a_missing_slice() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), false);
    move_frame(&f, 5, [-100.0, 50.0, 314.0]); // 310 expected
    let e = err(&f);
    assert!(e.contains("missing slice") && e.contains("frame 6"), "{e}");
}

#[test]
fn uneven_frame_spacing_keeps_the_measured_positions() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), false);
    move_frame(&f, 3, [-100.0, 50.0, 306.3]);
    let (img, info) = dicom::read(&f, &DicomReadOptions::default()).unwrap();
    let t = img.grid().slice_positions.expect("a rectilinear k axis");
    assert!((t.offsets()[3] - 6.3).abs() < 1e-9, "{:?}", t.offsets());
    assert_eq!(info.slice_axis, "rectilinear");
}

#[test]
fn differing_per_frame_orientation_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), true);
    let (c, s) = (0.1f64.cos(), 0.1f64.sin());
    edit_frame(&f, 4, |item| {
        set_in_seq(
            item,
            tags::PLANE_ORIENTATION_SEQUENCE,
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds(&[c, s, 0.0, -s, c, 0.0]),
        )
    });
    let e = err(&f);
    assert!(
        e.contains("ImageOrientationPatient (0020,0037) of frame 5")
            && e.contains("inconsistent orientation"),
        "{e}"
    );
}

#[test]
fn differing_per_frame_pixel_spacing_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), true);
    edit_frame(&f, 1, |item| {
        set_in_seq(
            item,
            tags::PIXEL_MEASURES_SEQUENCE,
            tags::PIXEL_SPACING,
            VR::DS,
            "0.9\\0.9",
        )
    });
    let e = err(&f);
    assert!(e.contains("PixelSpacing (0028,0030) of frame 2"), "{e}");
}

#[test]
fn missing_plane_position_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let f = plain(dir.path(), false);
    edit_frame(&f, 2, |item| {
        item.remove_element(tags::PLANE_POSITION_SEQUENCE);
    });
    let e = err(&f);
    assert!(
        e.contains("PlanePositionSequence") && e.contains("frame 3") && e.contains("missing"),
        "{e}"
    );
}
