//! DICOM single-frame series: written by medsurf's writer, read back by its reader.

mod dicom_support;

use dicom_support::*;
use glam::{DMat3, DVec3};
use medsurf::io::dicom::{self, DicomReadOptions, SeriesWriteOptions};
use medsurf::io::Image;
use medsurf::phantom;
use medsurf::volume::{Grid, Volume};

fn scalar(img: Image) -> Volume<f32> {
    match img {
        Image::Scalar(v) => v,
        Image::Labels(_) => panic!("expected a scalar image"),
    }
}

fn hu_opts() -> SeriesWriteOptions {
    SeriesWriteOptions {
        rescale_slope: 0.5,
        rescale_intercept: -1024.0,
        shuffle_seed: Some(7),
        ..Default::default()
    }
}

#[test]
fn oblique_anisotropic_far_origin_round_trip_with_negative_hu() {
    let dir = tempfile::tempdir().unwrap();
    let vol = ramp(oblique_grid([9, 6, 5]));
    let files = dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    assert_eq!(files.len(), 5);
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let back = scalar(img);
    let err = max_world_err(&vol.grid, &back.grid);
    assert!(
        err < 1e-6,
        "index→world differs by {err} mm: {:?} vs {:?}",
        vol.grid,
        back.grid
    );
    assert_eq!(vol.as_fortran_slice(), back.as_fortran_slice());
    assert!(back.as_fortran_slice().iter().any(|&v| v < -1000.0));
    assert_eq!(info.files, 5);
    assert_eq!(info.kind, "series");
    assert!((info.slice_step - 2.5).abs() < 1e-9);
    assert_eq!(info.pixel_spacing, [1.3, 0.7]);
}

#[test]
fn phantom_label_series_round_trip() {
    let p = phantom::load("sphere-oblique").unwrap();
    let lm = p.voxelise();
    let f: Vec<f32> = lm
        .volume
        .as_fortran_slice()
        .iter()
        .map(|&v| v as f32)
        .collect();
    let vol = Volume::from_fortran_vec(lm.volume.grid, f);
    let dir = tempfile::tempdir().unwrap();
    let opts = SeriesWriteOptions {
        shuffle_seed: Some(3),
        ..Default::default()
    };
    dicom::write_series(dir.path(), &vol, &opts).unwrap();
    let (img, _) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let Image::Labels(back) = img else {
        panic!("a label series should come back as labels")
    };
    assert!(max_world_err(&lm.volume.grid, &back.volume.grid) < 1e-6);
    assert_eq!(lm.volume.as_fortran_slice(), back.volume.as_fortran_slice());
}

#[test]
fn phantom_intensity_series_round_trip() {
    let p = phantom::load("sphere-aniso").unwrap();
    let inten = p.intensity(p.labels()[0]);
    // Quantise to the int16 lattice the writer stores so the comparison is exact.
    let q: Vec<f32> = inten
        .as_fortran_slice()
        .iter()
        .map(|&v| ((v as f64 + 1024.0) / 0.5).round() as f32 * 0.5 - 1024.0)
        .collect();
    let vol = Volume::from_fortran_vec(inten.grid, q);
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    let (img, _) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let back = scalar(img);
    assert!(max_world_err(&vol.grid, &back.grid) < 1e-6);
    assert_eq!(vol.as_fortran_slice(), back.as_fortran_slice());
}

#[test]
fn reverse_slice_order_gives_the_same_world_samples() {
    // k axis opposite to row × column: written positions descend along the normal.
    let mut g = oblique_grid([5, 4, 6]);
    g.direction.z_axis = -g.direction.z_axis;
    let vol = ramp(g);
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    let (img, _) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let back = scalar(img);
    // Same voxel → same world point → same value, whatever the index order.
    let [nx, ny, nz] = g.dims;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let w = g.to_world(DVec3::new(i as f64, j as f64, k as f64));
                let kb = nz - 1 - k;
                let wb = back
                    .grid
                    .to_world(DVec3::new(i as f64, j as f64, kb as f64));
                assert!((w - wb).length() < 1e-6);
                assert_eq!(vol.data[[i, j, k]], back.data[[i, j, kb]]);
            }
        }
    }
    assert!(back.grid.slice_normal().dot(g.direction.z_axis) < 0.0);
}

#[test]
fn two_series_in_one_folder_are_listed_and_series_uid_picks_one() {
    let dir = tempfile::tempdir().unwrap();
    let a = ramp(oblique_grid([4, 3, 3]));
    let b = ramp(Grid::new(
        [3, 3, 4],
        [1.0, 1.0, 2.0],
        DVec3::new(10.0, 20.0, 30.0),
    ));
    let oa = SeriesWriteOptions {
        series_uid: Some("1.2.826.0.1.3680043.10.1.1".into()),
        description: "first series".into(),
        ..hu_opts()
    };
    let ob = SeriesWriteOptions {
        series_uid: Some("1.2.826.0.1.3680043.10.1.2".into()),
        description: "second series".into(),
        ..hu_opts()
    };
    dicom::write_series(&dir.path().join("a"), &a, &oa).unwrap();
    dicom::write_series(&dir.path().join("b/deeper"), &b, &ob).unwrap();
    let err = dicom::read(dir.path(), &DicomReadOptions::default())
        .unwrap_err()
        .to_string();
    for s in [
        "1.2.826.0.1.3680043.10.1.1",
        "first series",
        "1.2.826.0.1.3680043.10.1.2",
        "second series",
    ] {
        assert!(err.contains(s), "{err}");
    }
    let opts = DicomReadOptions {
        series_uid: Some("1.2.826.0.1.3680043.10.1.2".into()),
        ..Default::default()
    };
    let (img, info) = dicom::read(dir.path(), &opts).unwrap();
    assert_eq!(info.series_description, "second series");
    assert_eq!(scalar(img).as_fortran_slice(), b.as_fortran_slice());
    let bad = DicomReadOptions {
        series_uid: Some("9.9.9".into()),
        ..Default::default()
    };
    let err = dicom::read(dir.path(), &bad).unwrap_err().to_string();
    assert!(
        err.contains("9.9.9") && err.contains("first series"),
        "{err}"
    );
}

#[test]
fn single_file_reads_as_one_slice() {
    let dir = tempfile::tempdir().unwrap();
    let vol = ramp(oblique_grid([4, 3, 1]));
    let files = dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    let (img, info) = dicom::read(&files[0], &DicomReadOptions::default()).unwrap();
    let back = scalar(img);
    assert!(max_world_err(&vol.grid, &back.grid) < 1e-6);
    assert!(info.spacing_source.contains("SliceThickness"));
}

#[test]
fn tilted_stack_is_refused_by_default_and_sheared_on_request() {
    let mut g = oblique_grid([5, 4, 6]);
    // k axis leaning 10° towards the column direction: a gantry-tilted acquisition.
    let n = g.direction.x_axis.cross(g.direction.y_axis);
    let t = 10f64.to_radians();
    g.direction = DMat3::from_cols(
        g.direction.x_axis,
        g.direction.y_axis,
        (n * t.cos() + g.direction.y_axis * t.sin()).normalize(),
    );
    let vol = ramp(g);
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    let err = dicom::read(dir.path(), &DicomReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("gantry tilt") && err.contains("ImagePositionPatient"),
        "{err}"
    );
    let opts = DicomReadOptions {
        allow_tilt: true,
        ..Default::default()
    };
    let (img, info) = dicom::read(dir.path(), &opts).unwrap();
    let back = scalar(img);
    assert!(
        max_world_err(&g, &back.grid) < 1e-6,
        "{:?} vs {:?}",
        g,
        back.grid
    );
    assert!(
        (info.tilt_degrees - 10.0).abs() < 1e-6,
        "{}",
        info.tilt_degrees
    );
    assert_eq!(back.as_fortran_slice(), vol.as_fortran_slice());
}

#[test]
fn explicit_file_list_reads_like_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let vol = ramp(oblique_grid([4, 3, 5]));
    let mut files = dicom::write_series(dir.path(), &vol, &hu_opts()).unwrap();
    files.reverse();
    let (img, info) = dicom::read_files(dir.path(), &files, &DicomReadOptions::default()).unwrap();
    assert_eq!(info.files, 5);
    assert_eq!(scalar(img).as_fortran_slice(), vol.as_fortran_slice());
}
