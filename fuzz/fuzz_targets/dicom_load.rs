//! Bytes → one DICOM file → `io::dicom::probe` (what `batch` sizes a case with) and
//! `io::dicom::read_input` (what `medsurf run`/`info` load with: classic slice, enhanced
//! multi-frame or SEG, chosen by the file's SOP class / modality).
//!
//! The DICOM reader works on paths (dicom-object opens the file, twice: header, then
//! pixel data), so the input is written to one temporary file per process and reused.
#![no_main]

use libfuzzer_sys::fuzz_target;
use medsurf::io::dicom;
use std::path::PathBuf;
use std::sync::OnceLock;

fn scratch() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let base = std::env::var_os("MEDSURF_FUZZ_TMP")
            .map(PathBuf::from)
            .unwrap_or_else(std::env::temp_dir);
        base.join(format!("medsurf-fuzz-dicom-{}.dcm", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    // libfuzzer-sys installs a panic hook that aborts, so even a panic the loader catches
    // (the pixel-data codecs run under `catch_unwind`, turning a codec panic into an error)
    // would count as a crash. Restore the default hook: a panic that escapes the loader
    // still reaches libfuzzer-sys's own `catch_unwind`, which aborts — still a finding.
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| drop(std::panic::take_hook()));
    let p = scratch();
    std::fs::write(p, data).expect("scratch file writable");
    let _ = dicom::probe(p);
    let _ = dicom::read_input(p, &dicom::DicomReadOptions::default());
});
