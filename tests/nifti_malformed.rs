//! Malformed NIfTI corpus: every file is refused with an error naming the problem, never a
//! panic. The corrupt files are built here by writing a valid file and patching bytes.

mod nifti_support;

use glam::{DMat3, DVec3};
use medsurf::io::nifti;
use medsurf::volume::{Grid, Volume};
use nifti_support::*;
use std::path::{Path, PathBuf};

/// A valid uncompressed NIfTI-1 label file (uint8) with an oblique sform, as bytes.
fn valid_nii(dir: &Path, dims: [usize; 3]) -> Vec<u8> {
    let grid = Grid {
        dims,
        spacing: [1.0, 2.0, 3.0],
        origin: DVec3::new(5.0, 6.0, 7.0),
        direction: DMat3::from_rotation_x(0.3),
        slice_positions: None,
    };
    let n = grid.len();
    let vals: Vec<u16> = (0..n).map(|i| ((i * 31 + i / 7) % 11) as u16).collect();
    let p = dir.join("valid.nii");
    nifti::write_labels(&p, &Volume::from_fortran_vec(grid, vals)).unwrap();
    std::fs::read(&p).unwrap()
}

fn put(b: &mut [u8], off: usize, bytes: &[u8]) {
    b[off..off + bytes.len()].copy_from_slice(bytes);
}

/// Writes `bytes` under `name` and reads it; returns the error message.
fn read_err(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let p: PathBuf = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    match nifti::read(&p) {
        Ok((img, info)) => panic!("{name}: expected an error, got {:?} {info:?}", img.grid()),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains(name), "message should name the file: {msg}");
            msg
        }
    }
}

fn assert_mentions(msg: &str, words: &[&str]) {
    for w in words {
        assert!(msg.contains(w), "expected {w:?} in: {msg}");
    }
}

#[test]
fn truncated_gzip() {
    let dir = tempfile::tempdir().unwrap();
    let gz = gzip(&valid_nii(dir.path(), [40, 30, 20]));
    for cut in [
        1,
        10,
        100,
        gz.len() / 2,
        gz.len() - 9,
        gz.len() - 4,
        gz.len() - 1,
    ] {
        let msg = read_err(dir.path(), "cut.nii.gz", &gz[..cut]);
        assert!(
            msg.contains("truncated") || msg.contains("corrupt"),
            "cut {cut}: {msg}"
        );
    }
    let msg = read_err(dir.path(), "half.nii.gz", &gz[..gz.len() / 2]);
    assert_mentions(&msg, &["truncated"]);
}

#[test]
fn corrupt_gzip_data() {
    let dir = tempfile::tempdir().unwrap();
    let mut gz = gzip(&valid_nii(dir.path(), [40, 30, 20]));
    let n = gz.len();
    for b in &mut gz[n / 2..n / 2 + 16] {
        *b ^= 0x5a;
    }
    let msg = read_err(dir.path(), "bad.nii.gz", &gz);
    assert_mentions(&msg, &["gzip"]);
}

#[test]
fn truncated_nii() {
    let dir = tempfile::tempdir().unwrap();
    let nii = valid_nii(dir.path(), [8, 8, 8]);
    let msg = read_err(dir.path(), "short.nii", &nii[..nii.len() - 1]);
    assert_mentions(&msg, &["truncated", "8 × 8 × 8"]);
    let msg = read_err(dir.path(), "hdr.nii", &nii[..200]);
    assert_mentions(&msg, &["truncated", "348"]);
    let msg = read_err(dir.path(), "empty.nii", &[]);
    assert_mentions(&msg, &["truncated"]);
}

#[test]
fn vox_offset_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    put(&mut nii, 108, &1.0e6f32.to_le_bytes());
    let msg = read_err(dir.path(), "past.nii", &nii);
    assert_mentions(&msg, &["`vox_offset`", "past the end"]);
    let msg = read_err(dir.path(), "past.nii.gz", &gzip(&nii));
    assert_mentions(&msg, &["`vox_offset`", "past the end"]);
    put(&mut nii, 108, &100f32.to_le_bytes());
    let msg = read_err(dir.path(), "early.nii", &nii);
    assert_mentions(
        &msg,
        &[
            "`vox_offset`",
            "100 is before the end of the 348-byte header",
        ],
    );
    put(&mut nii, 108, &352.5f32.to_le_bytes());
    let msg = read_err(dir.path(), "frac.nii", &nii);
    assert_mentions(&msg, &["`vox_offset`", "352.5"]);
    put(&mut nii, 108, &f32::NAN.to_le_bytes());
    let msg = read_err(dir.path(), "nan.nii", &nii);
    assert_mentions(&msg, &["`vox_offset`", "NaN"]);
}

#[test]
fn absurd_dims() {
    let dir = tempfile::tempdir().unwrap();
    // 10^12 voxels in NIfTI-2 (NIfTI-1 dims are i16).
    let mut h = Hdr::new(2, [10_000, 10_000, 10_000], 2, 8);
    h.sform_code = 0;
    let file = h.file(&[0; 64]);
    let msg = read_err(dir.path(), "huge.nii", &file);
    assert_mentions(&msg, &["`dim`", "10000 × 10000 × 10000", "voxels"]);
    let msg = read_err(dir.path(), "huge.nii.gz", &gzip(&file));
    assert_mentions(&msg, &["`dim`", "voxels"]);
    // Overflowing products.
    let h = Hdr::new(2, [i64::MAX, i64::MAX, 2], 2, 8);
    let msg = read_err(dir.path(), "overflow.nii", &h.file(&[]));
    assert_mentions(&msg, &["`dim`"]);
    // Within the voxel cap but far beyond what a small gzip file can inflate to.
    let h = Hdr::new(1, [30_000, 30_000, 4], 4, 16);
    let msg = read_err(dir.path(), "bomb.nii.gz", &gzip(&h.file(&[0; 64])));
    assert_mentions(&msg, &["`dim`", "gzip"]);
    // ... or what a .nii holds.
    let msg = read_err(dir.path(), "big.nii", &h.file(&[0; 64]));
    assert_mentions(&msg, &["truncated", "30000 × 30000 × 4"]);
}

#[test]
fn bad_dims() {
    let dir = tempfile::tempdir().unwrap();
    let nii = valid_nii(dir.path(), [4, 4, 4]);
    let with_dim = |i: usize, v: i16, ndim: i16| {
        let mut b = nii.clone();
        put(&mut b, 40, &ndim.to_le_bytes());
        put(&mut b, 40 + 2 * i, &v.to_le_bytes());
        b
    };
    let msg = read_err(dir.path(), "zero.nii", &with_dim(2, 0, 3));
    assert_mentions(&msg, &["`dim[2]`", "0"]);
    let msg = read_err(dir.path(), "neg.nii", &with_dim(3, -4, 3));
    assert_mentions(&msg, &["`dim[3]`", "-4"]);
    let msg = read_err(dir.path(), "ndim.nii", &with_dim(0, 9, 9));
    assert_mentions(&msg, &["`dim[0]`", "9"]);
    let msg = read_err(dir.path(), "series.nii", &with_dim(4, 5, 4));
    assert_mentions(&msg, &["`dim[4]`", "5"]);
}

#[test]
fn nan_in_srow() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    put(&mut nii, 280 + 4, &f32::NAN.to_le_bytes());
    let msg = read_err(dir.path(), "nan_srow.nii", &nii);
    assert_mentions(&msg, &["`srow_x`", "NaN"]);
    put(&mut nii, 280 + 4, &0f32.to_le_bytes());
    put(&mut nii, 312 + 12, &f32::INFINITY.to_le_bytes());
    let msg = read_err(dir.path(), "inf_srow.nii", &nii);
    assert_mentions(&msg, &["`srow_z`", "inf"]);
}

#[test]
fn bad_qform() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    put(&mut nii, 254, &0i16.to_le_bytes()); // sform_code 0: the qform decides
    let mut b = nii.clone();
    put(&mut b, 256, &f32::NAN.to_le_bytes());
    let msg = read_err(dir.path(), "q_nan.nii", &b);
    assert_mentions(&msg, &["quatern_b", "NaN"]);
    let mut b = nii.clone();
    put(&mut b, 256, &0.9f32.to_le_bytes());
    put(&mut b, 260, &0.9f32.to_le_bytes());
    let msg = read_err(dir.path(), "q_norm.nii", &b);
    assert_mentions(&msg, &["quatern_b", "unit quaternion"]);
    let mut b = nii.clone();
    put(&mut b, 80, &(-1.0f32).to_le_bytes());
    let msg = read_err(dir.path(), "q_negpix.nii", &b);
    assert_mentions(&msg, &["`pixdim[1]`", "-1"]);
    let mut b = nii.clone();
    put(&mut b, 272, &f32::NEG_INFINITY.to_le_bytes());
    let msg = read_err(dir.path(), "q_off.nii", &b);
    assert_mentions(&msg, &["qoffset", "inf"]);
}

#[test]
fn zero_pixdim_without_affine() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    put(&mut nii, 252, &0i16.to_le_bytes());
    put(&mut nii, 254, &0i16.to_le_bytes());
    put(&mut nii, 84, &0f32.to_le_bytes());
    let msg = read_err(dir.path(), "pix0.nii", &nii);
    assert_mentions(&msg, &["`pixdim[2]`", "0 is not a valid voxel size"]);
    put(&mut nii, 84, &f32::NAN.to_le_bytes());
    let msg = read_err(dir.path(), "pixnan.nii", &nii);
    assert_mentions(&msg, &["`pixdim[2]`", "NaN"]);
}

#[test]
fn singular_sform() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    // srow_z = srow_y: rank 2.
    let row_y = nii[296..312].to_vec();
    put(&mut nii, 312, &row_y);
    let msg = read_err(dir.path(), "singular.nii", &nii);
    assert_mentions(&msg, &["srow", "singular"]);
    // An all-zero column.
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    for r in 0..3 {
        put(&mut nii, 280 + 16 * r + 8, &0f32.to_le_bytes());
    }
    let msg = read_err(dir.path(), "zero_col.nii", &nii);
    assert_mentions(&msg, &["srow", "singular"]);
}

#[test]
fn unsupported_datatype() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = valid_nii(dir.path(), [4, 4, 4]);
    for (code, name) in [
        (32i16, "complex64"),
        (128, "RGB24"),
        (1536, "float128"),
        (77, "unknown"),
    ] {
        put(&mut nii, 70, &code.to_le_bytes());
        let msg = read_err(dir.path(), "dtype.nii", &nii);
        assert_mentions(
            &msg,
            &["`datatype`", &code.to_string(), name, "not supported"],
        );
    }
}

#[test]
fn wrong_sizeof_hdr_or_magic() {
    let dir = tempfile::tempdir().unwrap();
    let nii = valid_nii(dir.path(), [4, 4, 4]);
    let mut b = nii.clone();
    put(&mut b, 0, &349i32.to_le_bytes());
    let msg = read_err(dir.path(), "size.nii", &b);
    assert_mentions(&msg, &["`sizeof_hdr`", "349", "348"]);
    let msg = read_err(dir.path(), "size.nii.gz", &gzip(&b));
    assert_mentions(&msg, &["`sizeof_hdr`"]);
    let msg = read_err(
        dir.path(),
        "text.nii",
        b"hello, this is not an image at all",
    );
    assert_mentions(&msg, &["`sizeof_hdr`"]);
    let mut b = nii.clone();
    put(&mut b, 344, b"n+3\0");
    let msg = read_err(dir.path(), "magic.nii", &b);
    assert_mentions(&msg, &["`magic`", "n+3"]);
    put(&mut b, 344, b"ni1\0");
    let msg = read_err(dir.path(), "pair.nii", &b);
    assert_mentions(&msg, &["`magic`", "pair"]);
    let mut h2 = Hdr::new(2, [2, 2, 2], 2, 8).file(&[0; 8]);
    put(&mut h2, 4, b"n+1\0\0\0\0\0");
    let msg = read_err(dir.path(), "magic2.nii", &h2);
    assert_mentions(&msg, &["`magic`", "NIfTI-2"]);
}

#[test]
fn missing_file_is_an_io_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nope.nii.gz");
    let err = nifti::read(&p).unwrap_err();
    assert!(matches!(err, medsurf::error::Error::Io { .. }), "{err}");
    assert!(err.to_string().contains("nope.nii.gz"));
}

/// Every header byte overwritten with a few values, and random multi-byte damage: the
/// reader returns `Ok` or `Err`, never panics, never tries a giant allocation.
#[test]
fn header_byte_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let nii = valid_nii(dir.path(), [5, 4, 3]);
    let p = dir.path().join("fuzz.nii");
    let pz = dir.path().join("fuzz.nii.gz");
    let mut rng = 0x1234_5678_9abc_def0u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    for off in 0..352 {
        for v in [0x00u8, 0x80, 0xff] {
            let mut b = nii.clone();
            b[off] = v;
            std::fs::write(&p, &b).unwrap();
            let _ = nifti::read(&p);
        }
    }
    for round in 0..200 {
        let mut b = nii.clone();
        for _ in 0..(1 + next() % 6) {
            let off = (next() % 352) as usize;
            b[off] = next() as u8;
        }
        std::fs::write(&p, &b).unwrap();
        let _ = nifti::read(&p);
        if round % 10 == 0 {
            std::fs::write(&pz, gzip(&b)).unwrap();
            let _ = nifti::read(&pz);
        }
    }
}
