//! NIfTI reader/writer: round trips and hand-built headers (qform only, pixdim only,
//! scaling, big-endian, NIfTI-2).

mod nifti_support;

use glam::{DMat3, DVec3};
use medsurf::io::nifti::{self, NiftiInfo};
use medsurf::io::Image;
use medsurf::volume::{Grid, Volume};
use nifti_support::*;
use std::path::Path;

/// Anisotropic, oblique, far from the origin.
fn oblique_grid(dims: [usize; 3]) -> Grid {
    let axis = DVec3::new(1.0, 2.0, 3.0).normalize();
    Grid {
        dims,
        spacing: [0.7, 1.3, 2.5],
        origin: DVec3::new(-312.25, 1207.3, -845.1),
        direction: DMat3::from_axis_angle(axis, 0.4),
        slice_positions: None,
    }
}

fn assert_grid_close(a: &Grid, b: &Grid, tol: f64) {
    assert_eq!(a.dims, b.dims);
    for i in 0..3 {
        assert!(
            close(a.spacing[i], b.spacing[i], tol),
            "spacing {:?} vs {:?}",
            a.spacing,
            b.spacing
        );
        assert!(
            close(a.origin[i], b.origin[i], tol),
            "origin {} vs {}",
            a.origin,
            b.origin
        );
    }
    let (da, db) = (a.direction.to_cols_array(), b.direction.to_cols_array());
    for i in 0..9 {
        assert!(
            (da[i] - db[i]).abs() <= tol,
            "direction {:?} vs {:?}",
            da,
            db
        );
    }
}

fn read_labels(path: &Path) -> (Volume<u16>, NiftiInfo) {
    match nifti::read(path).unwrap() {
        (Image::Labels(l), info) => (l.volume, info),
        (Image::Scalar(_), info) => panic!("expected labels, got scalar ({info:?})"),
    }
}

fn read_scalar(path: &Path) -> (Volume<f32>, NiftiInfo) {
    match nifti::read(path).unwrap() {
        (Image::Scalar(v), info) => (v, info),
        (Image::Labels(_), info) => panic!("expected scalar, got labels ({info:?})"),
    }
}

fn pattern(n: usize, modulo: usize) -> Vec<u16> {
    (0..n)
        .map(|i| ((i * 7919 + i / 13) % modulo) as u16)
        .collect()
}

#[test]
fn labels_roundtrip_nii_and_gz_oblique() {
    let dir = tempfile::tempdir().unwrap();
    let grid = oblique_grid([7, 5, 4]);
    for (modulo, dtype) in [(200, "uint8"), (40000, "uint16")] {
        let vol = Volume::from_fortran_vec(grid, pattern(grid.len(), modulo));
        for name in ["a.nii", "a.nii.gz"] {
            let p = dir.path().join(name);
            nifti::write_labels(&p, &vol).unwrap();
            let (back, info) = read_labels(&p);
            assert_eq!(
                back.as_fortran_slice(),
                vol.as_fortran_slice(),
                "{name} {dtype}"
            );
            assert_grid_close(&back.grid, &grid, 1e-6);
            assert_eq!(info.datatype, dtype);
            assert_eq!(info.version, 1);
            assert_eq!((info.sform_code, info.qform_code), (1, 1));
            assert_eq!(info.affine_source, "sform");
        }
    }
    // The .gz really is compressed; the .nii is header + raw data.
    let raw = std::fs::read(dir.path().join("a.nii")).unwrap();
    assert_eq!(raw.len(), 352 + 2 * grid.len());
    let gz = std::fs::read(dir.path().join("a.nii.gz")).unwrap();
    assert_eq!(&gz[..2], &[0x1f, 0x8b]);
}

#[test]
fn scalar_roundtrip_nii_and_gz_keeps_nan() {
    let dir = tempfile::tempdir().unwrap();
    let grid = oblique_grid([6, 4, 3]);
    let mut vals: Vec<f32> = (0..grid.len()).map(|i| (i as f32 - 30.0) * 0.37).collect();
    vals[5] = f32::NAN;
    vals[6] = f32::INFINITY;
    vals[7] = -1e-30;
    let vol = Volume::from_fortran_vec(grid, vals.clone());
    for name in ["s.nii", "s.nii.gz"] {
        let p = dir.path().join(name);
        nifti::write_scalar(&p, &vol).unwrap();
        let (back, info) = read_scalar(&p);
        assert_eq!(info.datatype, "float32");
        for (a, b) in back.as_fortran_slice().iter().zip(&vals) {
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{a} vs {b}"
            );
        }
        assert_grid_close(&back.grid, &grid, 1e-6);
    }
}

/// The written qform alone reproduces the grid, including a left-handed one (qfac = -1).
#[test]
fn written_qform_matches_sform() {
    let dir = tempfile::tempdir().unwrap();
    let pi = std::f64::consts::PI;
    let rotations = [
        DMat3::IDENTITY,
        DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.4),
        DMat3::from_rotation_x(pi),
        DMat3::from_rotation_y(pi),
        DMat3::from_rotation_z(pi), // RAS identity seen from LPS
        DMat3::from_axis_angle(DVec3::new(1.0, 1.0, 0.0).normalize(), pi),
        DMat3::from_rotation_z(0.5 * pi),
    ];
    for (rot, left_handed) in rotations.iter().flat_map(|r| [(*r, false), (*r, true)]) {
        let mut grid = oblique_grid([3, 4, 5]);
        grid.direction = rot;
        if left_handed {
            grid.direction.z_axis = -grid.direction.z_axis;
        }
        let vol = Volume::from_fortran_vec(grid, pattern(grid.len(), 9));
        let p = dir.path().join("q.nii");
        nifti::write_labels(&p, &vol).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        let qfac = f32::from_le_bytes(bytes[76..80].try_into().unwrap());
        assert_eq!(qfac, if left_handed { -1.0 } else { 1.0 });
        bytes[254..256].copy_from_slice(&0i16.to_le_bytes()); // sform_code = 0
        std::fs::write(&p, &bytes).unwrap();
        let (back, info) = read_labels(&p);
        assert_eq!(info.affine_source, "qform");
        assert_grid_close(&back.grid, &grid, 1e-6);
        assert_eq!(back.grid.is_left_handed(), left_handed);
    }
}

/// A sheared direction cannot be a qform: sform only, read back exactly.
#[test]
fn sheared_direction_writes_sform_only() {
    let dir = tempfile::tempdir().unwrap();
    let mut grid = oblique_grid([3, 3, 3]);
    grid.direction.y_axis = (grid.direction.y_axis + 0.3 * grid.direction.x_axis).normalize();
    let vol = Volume::from_fortran_vec(grid, pattern(grid.len(), 3));
    let p = dir.path().join("shear.nii.gz");
    nifti::write_labels(&p, &vol).unwrap();
    let (back, info) = read_labels(&p);
    assert_eq!((info.sform_code, info.qform_code), (1, 0));
    assert_grid_close(&back.grid, &grid, 1e-6);
}

#[test]
fn qform_only_with_qfac_minus_one() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = Hdr::new(1, [2, 3, 4], 2, 8);
    // 90° about z: a = cos 45°, d = sin 45°.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    h.qform_code = 1;
    h.quatern = [0.0, 0.0, s];
    h.qoffset = [10.0, 20.0, 30.0];
    h.pixdim = [-1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0];
    let data: Vec<u8> = (0..24).collect();
    let p = dir.path().join("qform.nii");
    std::fs::write(&p, h.file(&data)).unwrap();
    let (vol, info) = read_labels(&p);
    assert_eq!(info.affine_source, "qform");
    assert_eq!(
        vol.as_fortran_slice(),
        (0..24u16).collect::<Vec<_>>().as_slice()
    );
    // RAS columns: R·diag(2, 3, -4) = (0,2,0), (-3,0,0), (0,0,-4); LPS negates x and y.
    let want = Grid {
        dims: [2, 3, 4],
        spacing: [2.0, 3.0, 4.0],
        origin: DVec3::new(-10.0, -20.0, 30.0),
        direction: DMat3::from_cols(-DVec3::Y, DVec3::X, -DVec3::Z),
        slice_positions: None,
    };
    assert_grid_close(&vol.grid, &want, 1e-6);
    assert!(vol.grid.is_left_handed());
    let p0 = vol.grid.to_world(DVec3::new(1.0, 0.0, 0.0));
    assert!((p0 - DVec3::new(-10.0, -22.0, 30.0)).length() < 1e-6);
}

#[test]
fn qfac_zero_is_read_as_one() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = Hdr::new(1, [2, 2, 2], 2, 8);
    h.qform_code = 2;
    h.pixdim = [0.0, 1.5, 1.5, 2.0, 0.0, 0.0, 0.0, 0.0];
    let p = dir.path().join("q0.nii");
    std::fs::write(&p, h.file(&[1; 8])).unwrap();
    let (vol, _) = read_labels(&p);
    let want = Grid {
        dims: [2, 2, 2],
        spacing: [1.5, 1.5, 2.0],
        origin: DVec3::ZERO,
        direction: DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)),
        slice_positions: None,
    };
    assert_grid_close(&vol.grid, &want, 1e-9);
}

#[test]
fn pixdim_only_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = Hdr::new(1, [3, 2, 2], 512, 16);
    h.pixdim = [1.0, 0.5, 0.75, 3.0, 0.0, 0.0, 0.0, 0.0];
    let data: Vec<u16> = (0..12).map(|v| v * 1000).collect();
    let p = dir.path().join("pix.nii");
    std::fs::write(&p, h.file(&u16_bytes(&data, false))).unwrap();
    let (vol, info) = read_labels(&p);
    assert_eq!(info.affine_source, "pixdim");
    assert_eq!(info.datatype, "uint16");
    assert_eq!(vol.as_fortran_slice(), data.as_slice());
    let want = Grid {
        dims: [3, 2, 2],
        spacing: [0.5, 0.75, 3.0],
        origin: DVec3::ZERO,
        direction: DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)),
        slice_positions: None,
    };
    assert_grid_close(&vol.grid, &want, 1e-9);
}

#[test]
fn int16_slope_and_inter_give_scalar() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = Hdr::new(1, [4, 2, 1], 4, 16);
    h.scl_slope = 2.0;
    h.scl_inter = -1024.0;
    let raw: Vec<i16> = vec![0, 1, 512, 513, -3, 1000, 32767, -32768];
    let p = dir.path().join("ct.nii.gz");
    std::fs::write(&p, gzip(&h.file(&i16_bytes(&raw, false)))).unwrap();
    let (vol, info) = read_scalar(&p);
    assert_eq!((info.scl_slope, info.scl_inter), (2.0, -1024.0));
    let want: Vec<f32> = raw.iter().map(|&v| 2.0 * v as f32 - 1024.0).collect();
    assert_eq!(vol.as_fortran_slice(), want.as_slice());
}

#[test]
fn label_detection_after_scaling() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("l.nii");
    // uint8 with slope 1 → labels.
    let mut h = Hdr::new(1, [4, 1, 1], 2, 8);
    std::fs::write(&p, h.file(&[0, 1, 2, 255])).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[0, 1, 2, 255]);
    // slope 0 means no scaling.
    h.scl_slope = 0.0;
    h.scl_inter = 7.0;
    std::fs::write(&p, h.file(&[0, 1, 2, 255])).unwrap();
    let (v, info) = read_labels(&p);
    assert_eq!(v.as_fortran_slice(), &[0, 1, 2, 255]);
    assert_eq!((info.scl_slope, info.scl_inter), (1.0, 0.0));
    // Integer slope and inter that stay in 0..=65535 → labels.
    h.scl_slope = 2.0;
    h.scl_inter = 10.0;
    std::fs::write(&p, h.file(&[0, 1, 2, 255])).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[10, 12, 14, 520]);
    // A fractional result → scalar.
    h.scl_slope = 0.5;
    h.scl_inter = 0.0;
    std::fs::write(&p, h.file(&[0, 1, 2, 255])).unwrap();
    assert_eq!(
        read_scalar(&p).0.as_fortran_slice(),
        &[0.0, 0.5, 1.0, 127.5]
    );
    // int16 with non-negative values → labels; a negative value → scalar.
    let h = Hdr::new(1, [3, 1, 1], 4, 16);
    std::fs::write(&p, h.file(&i16_bytes(&[0, 5, 32767], false))).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[0, 5, 32767]);
    std::fs::write(&p, h.file(&i16_bytes(&[0, -5, 3], false))).unwrap();
    assert_eq!(read_scalar(&p).0.as_fortran_slice(), &[0.0, -5.0, 3.0]);
    // A segmentation saved as float32 (whole numbers in 0..=65535) is a label map;
    // fractions, negatives or NaN make it an intensity image.
    let h = Hdr::new(1, [2, 1, 1], 16, 32);
    std::fs::write(&p, h.file(&f32_bytes(&[1.0, 2.0], false))).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[1, 2]);
    std::fs::write(&p, h.file(&f32_bytes(&[1.0, 2.5], false))).unwrap();
    assert_eq!(read_scalar(&p).0.as_fortran_slice(), &[1.0, 2.5]);
    std::fs::write(&p, h.file(&f32_bytes(&[1.0, f32::NAN], false))).unwrap();
    assert!(read_scalar(&p).0.as_fortran_slice()[1].is_nan());
}

#[test]
fn all_integer_datatypes() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.nii");
    let vals = [0i64, 1, 2, 300];
    let cases: [(i16, usize); 8] = [
        (2, 1),
        (256, 1),
        (4, 2),
        (512, 2),
        (8, 4),
        (768, 4),
        (1024, 8),
        (1280, 8),
    ];
    for (code, size) in cases {
        for big in [false, true] {
            let mut h = Hdr::new(1, [4, 1, 1], code, 8 * size as i16);
            h.big_endian = big;
            let mut data = Vec::new();
            for &v in &vals {
                let v = if size == 1 { v % 100 } else { v };
                let le = v.to_le_bytes();
                let mut b = le[..size].to_vec();
                if big {
                    b.reverse();
                }
                data.extend(b);
            }
            std::fs::write(&p, h.file(&data)).unwrap();
            let (v, _) = read_labels(&p);
            let want: Vec<u16> = vals
                .iter()
                .map(|&x| if size == 1 { x % 100 } else { x } as u16)
                .collect();
            assert_eq!(
                v.as_fortran_slice(),
                want.as_slice(),
                "datatype {code} big {big}"
            );
        }
    }
    // float64, big-endian.
    let mut h = Hdr::new(1, [2, 1, 1], 64, 64);
    h.big_endian = true;
    let data: Vec<u8> = [1.25f64, -3.5]
        .iter()
        .flat_map(|v| v.to_be_bytes())
        .collect();
    std::fs::write(&p, h.file(&data)).unwrap();
    assert_eq!(read_scalar(&p).0.as_fortran_slice(), &[1.25, -3.5]);
}

fn sform_hdr(version: u8, dims: [i64; 3], datatype: i16, bitpix: i16) -> Hdr {
    let mut h = Hdr::new(version, dims, datatype, bitpix);
    h.sform_code = 1;
    // RAS: i → (0, 0.8, 0), j → (-1.2, 0, 0), k → (0, 0, 2.5), origin far away.
    h.srow = [
        [0.0, -1.2, 0.0, 1000.5],
        [0.8, 0.0, 0.0, -2000.25],
        [0.0, 0.0, 2.5, 123.125],
    ];
    h
}

fn sform_grid(dims: [usize; 3]) -> Grid {
    Grid {
        dims,
        spacing: [0.8, 1.2, 2.5],
        origin: DVec3::new(-1000.5, 2000.25, 123.125),
        direction: DMat3::from_cols(-DVec3::Y, DVec3::X, DVec3::Z),
        slice_positions: None,
    }
}

#[test]
fn big_endian_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = sform_hdr(1, [3, 2, 2], 4, 16);
    h.big_endian = true;
    let raw: Vec<i16> = (0..12).map(|v| v * 100 - 300).collect();
    for name in ["be.nii", "be.nii.gz"] {
        let p = dir.path().join(name);
        let file = h.file(&i16_bytes(&raw, true));
        std::fs::write(
            &p,
            if name.ends_with(".gz") {
                gzip(&file)
            } else {
                file
            },
        )
        .unwrap();
        let (vol, info) = read_scalar(&p);
        assert_eq!(info.datatype, "int16");
        let want: Vec<f32> = raw.iter().map(|&v| v as f32).collect();
        assert_eq!(vol.as_fortran_slice(), want.as_slice());
        assert_grid_close(&vol.grid, &sform_grid([3, 2, 2]), 1e-7);
    }
}

#[test]
fn nifti2_file() {
    let dir = tempfile::tempdir().unwrap();
    for big in [false, true] {
        let mut h = sform_hdr(2, [2, 3, 2], 512, 16);
        h.big_endian = big;
        h.srow[0][3] = 1000.123456789; // f64 precision survives in NIfTI-2
        let data: Vec<u16> = (0..12).map(|v| v * 5000).collect();
        for name in ["n2.nii", "n2.nii.gz"] {
            let p = dir.path().join(name);
            let file = h.file(&u16_bytes(&data, big));
            std::fs::write(
                &p,
                if name.ends_with(".gz") {
                    gzip(&file)
                } else {
                    file
                },
            )
            .unwrap();
            let (vol, info) = read_labels(&p);
            assert_eq!(info.version, 2);
            assert_eq!(vol.as_fortran_slice(), data.as_slice());
            let mut want = sform_grid([2, 3, 2]);
            want.origin.x = -1000.123456789;
            assert_grid_close(&vol.grid, &want, 1e-12);
        }
    }
}

#[test]
fn gzip_detected_by_magic_not_extension() {
    let dir = tempfile::tempdir().unwrap();
    let h = sform_hdr(1, [2, 2, 1], 2, 8);
    let file = h.file(&[1, 2, 3, 4]);
    let p = dir.path().join("really_gz.nii");
    std::fs::write(&p, gzip(&file)).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[1, 2, 3, 4]);
    let p = dir.path().join("really_plain.nii.gz");
    std::fs::write(&p, &file).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[1, 2, 3, 4]);
    // Concatenated gzip members are one stream.
    let p = dir.path().join("multi.nii.gz");
    let mut multi = gzip(&file[..200]);
    multi.extend(gzip(&file[200..]));
    std::fs::write(&p, multi).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[1, 2, 3, 4]);
}

#[test]
fn single_volume_4d_and_extensions_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = sform_hdr(1, [2, 2, 1], 2, 8);
    h.dim = [5, 2, 2, 1, 1, 1, 0, 0];
    h.vox_offset = 400.0; // 48 bytes of (ignored) extension data
    let p = dir.path().join("4d.nii.gz");
    std::fs::write(&p, gzip(&h.file(&[9, 8, 7, 6]))).unwrap();
    assert_eq!(read_labels(&p).0.as_fortran_slice(), &[9, 8, 7, 6]);
    // A 2-D image is a grid with one slice.
    let mut h = sform_hdr(1, [2, 2, 1], 2, 8);
    h.dim = [2, 2, 2, 0, 0, 0, 0, 0];
    let p = dir.path().join("2d.nii");
    std::fs::write(&p, h.file(&[1, 2, 3, 4])).unwrap();
    assert_eq!(read_labels(&p).0.grid.dims, [2, 2, 1]);
}

#[test]
fn descrip_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.nii");
    let vol = Volume::from_fortran_vec(Grid::new([1, 1, 1], [1.0; 3], DVec3::ZERO), vec![1u16]);
    nifti::write_labels(&p, &vol).unwrap();
    assert!(read_labels(&p).1.descrip.starts_with("medsurf"));
}

#[test]
fn writer_errors_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("missing_dir").join("x.nii.gz");
    let vol = Volume::from_fortran_vec(Grid::new([1, 1, 1], [1.0; 3], DVec3::ZERO), vec![1u16]);
    assert!(nifti::write_labels(&p, &vol).is_err());
    let p = dir.path().join("wide.nii");
    let grid = Grid::new([40000, 1, 1], [1.0; 3], DVec3::ZERO);
    let err = nifti::write_labels(&p, &Volume::zeros(grid))
        .unwrap_err()
        .to_string();
    assert!(err.contains("dim[1]") && err.contains("32767"), "{err}");
    assert!(!p.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
