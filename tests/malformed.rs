//! The malformed-input corpus, across loaders: each input is built deterministically
//! here (a valid phantom file, then one field damaged), run through `medsurf run` (exit
//! 2, a message naming the file and the field, no panic) and, all together, through
//! `medsurf batch` (every case failed, the batch exits 1 and records each error).

use dicom_core::{PrimitiveValue, VR};
use dicom_dictionary_std::tags;
use dicom_object::mem::InMemElement;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn medsurf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medsurf"))
        .args(args)
        .output()
        .expect("medsurf runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// One corrupt input and the words its error must contain (besides its file name).
struct Bad {
    path: PathBuf,
    words: Vec<&'static str>,
}

fn put(b: &mut [u8], off: usize, bytes: &[u8]) {
    b[off..off + bytes.len()].copy_from_slice(bytes);
}

fn set_uint(path: &Path, tag: dicom_core::Tag, v: u16) {
    let mut obj = dicom_object::open_file(path).unwrap();
    obj.put(InMemElement::new(tag, VR::US, PrimitiveValue::from(v)));
    obj.write_to_file(path).unwrap();
}

/// Builds the corpus in `dir` (the file names say what is wrong).
fn corpus(dir: &Path) -> Vec<Bad> {
    let src = dir.join("src");
    std::fs::create_dir_all(&src).unwrap();
    let good = src.join("sphere.nii");
    let o = medsurf(&["phantom", "sphere", "-o", s(&good)]);
    assert!(o.status.success(), "{}", text(&o));
    let nii = std::fs::read(&good).unwrap();
    let dcm = src.join("dicom");
    let o = medsurf(&["phantom", "two-spheres", "-o", s(&dcm), "--format", "dicom"]);
    assert!(o.status.success(), "{}", text(&o));

    let c = dir.join("corpus");
    std::fs::create_dir_all(&c).unwrap();
    let mut out = Vec::new();
    let mut nifti = |name: &str, bytes: Vec<u8>, words: Vec<&'static str>| {
        let p = c.join(name);
        std::fs::write(&p, bytes).unwrap();
        out.push(Bad { path: p, words });
    };
    // gzip cut in the middle of the data
    let mut gz = Vec::new();
    {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(&mut gz, flate2::Compression::fast());
        e.write_all(&nii).unwrap();
        e.finish().unwrap();
    }
    nifti(
        "truncated_gzip.nii.gz",
        gz[..gz.len() / 2].to_vec(),
        vec!["truncated"],
    );
    // dims claiming 10^12 voxels (10000³)
    let mut b = nii.clone();
    for i in 0..3 {
        put(&mut b, 42 + 2 * i, &10000i16.to_le_bytes());
    }
    nifti("dims_1e12.nii", b, vec!["dim"]);
    // vox_offset past the end of the file
    let mut b = nii.clone();
    put(&mut b, 108, &1.0e9f32.to_le_bytes());
    nifti("vox_offset_past_end.nii", b, vec!["vox_offset"]);
    // NaN and zero spacing with no affine (pixdim decides the geometry)
    for (name, v) in [("nan_spacing.nii", f32::NAN), ("zero_spacing.nii", 0.0f32)] {
        let mut b = nii.clone();
        put(&mut b, 252, &0i16.to_le_bytes()); // qform_code
        put(&mut b, 254, &0i16.to_le_bytes()); // sform_code
        put(&mut b, 80, &v.to_le_bytes()); // pixdim[1]
        nifti(name, b, vec!["pixdim"]);
    }
    // NaN in the sform
    let mut b = nii.clone();
    put(&mut b, 280, &f32::NAN.to_le_bytes()); // srow_x[0]
    nifti("nan_srow.nii", b, vec!["srow"]);
    // unknown datatype code
    let mut b = nii.clone();
    put(&mut b, 70, &1234i16.to_le_bytes());
    nifti("unknown_datatype.nii", b, vec!["datatype"]);
    // bytes that are no image at all, and an empty file
    nifti(
        "not_an_image.nii",
        b"hello, not a volume\n".to_vec(),
        vec!["sizeof_hdr"],
    );
    nifti("empty_file.nii.gz", Vec::new(), vec!["truncated"]);

    // DICOM: a folder without DICOM files
    let nodcm = c.join("no_dicom_here");
    std::fs::create_dir_all(&nodcm).unwrap();
    std::fs::write(nodcm.join("notes.txt"), b"no slices\n").unwrap();
    std::fs::write(nodcm.join("IM0001"), vec![0u8; 300]).unwrap();
    out.push(Bad {
        path: nodcm,
        words: vec!["no DICOM file"],
    });
    let slices: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dcm.join("series"))
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .collect();
        v.sort();
        v
    };
    // DICOM series with a slice missing required tags
    for (name, tag, word) in [
        (
            "series_no_position",
            tags::IMAGE_POSITION_PATIENT,
            "ImagePositionPatient",
        ),
        ("series_no_rows", tags::ROWS, "Rows"),
        (
            "series_no_uid",
            tags::SERIES_INSTANCE_UID,
            "SeriesInstanceUID",
        ),
    ] {
        let d = c.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in &slices {
            std::fs::copy(f, d.join(f.file_name().unwrap())).unwrap();
        }
        let victim = d.join(slices[slices.len() / 2].file_name().unwrap());
        let mut obj = dicom_object::open_file(&victim).unwrap();
        obj.remove_element(tag);
        obj.write_to_file(&victim).unwrap();
        out.push(Bad {
            path: victim.clone(),
            words: vec![word],
        });
        // the batch sees the folder; `run` is checked on the folder too, naming the slice
        out.last_mut().unwrap().path = d;
        out.last_mut().unwrap().words.push(Box::leak(
            victim
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
                .into_boxed_str(),
        ));
    }
    // 1-bit SEG whose frame size no longer matches the packed pixel data
    let seg = dcm.join("seg.dcm");
    let rows = {
        let obj = dicom_object::open_file(&seg).unwrap();
        obj.element(tags::ROWS).unwrap().to_int::<u16>().unwrap()
    };
    let odd = c.join("seg_odd_rows.dcm");
    std::fs::copy(&seg, &odd).unwrap();
    set_uint(&odd, tags::ROWS, rows + 1);
    out.push(Bad {
        path: odd,
        words: vec!["PixelData", "frames"],
    });
    let odd = c.join("seg_huge_frames.dcm");
    std::fs::copy(&seg, &odd).unwrap();
    set_uint(&odd, tags::COLUMNS, 65535);
    set_uint(&odd, tags::ROWS, 65535);
    out.push(Bad {
        path: odd,
        words: vec!["PixelData"],
    });
    // a truncated SEG
    let cut = c.join("seg_truncated.dcm");
    let bytes = std::fs::read(&seg).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    out.push(Bad {
        path: cut,
        words: vec![],
    });
    out
}

#[test]
fn every_malformed_input_is_refused_naming_file_and_field() {
    let d = tempfile::tempdir().unwrap();
    let bad = corpus(d.path());
    let mut failures = Vec::new();
    for b in &bad {
        let out = d.path().join("o.vtp");
        let o = medsurf(&["run", s(&b.path), "-o", s(&out), "--preset", "raw"]);
        let msg = text(&o);
        let name = b.path.file_name().unwrap().to_string_lossy().into_owned();
        let ok = o.status.code() == Some(2)
            && !msg.contains("panicked")
            && msg.contains(&name)
            && b.words.iter().all(|w| msg.contains(w));
        if !ok {
            failures.push(format!("{name}: exit {:?}: {msg}", o.status.code()));
        }
        assert!(!out.exists(), "{name}: no model for a bad input");
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn a_batch_of_malformed_inputs_fails_case_by_case() {
    let d = tempfile::tempdir().unwrap();
    let bad = corpus(d.path());
    let out = d.path().join("out");
    let o = medsurf(&[
        "batch",
        s(&d.path().join("corpus")),
        "-o",
        s(&out),
        "--preset",
        "raw",
        "-q",
    ]);
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(1), "{msg}");
    assert!(!msg.contains("panicked"), "{msg}");
    let sm: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    // The folder without DICOM holds no case; every other input is one, and fails.
    let cases = sm["cases"].as_array().unwrap();
    assert_eq!(cases.len(), bad.len() - 1, "{sm}");
    for c in cases {
        assert_eq!(c["status"], "failed", "{c}");
        assert!(!c["error"].as_str().unwrap().is_empty());
    }
}
