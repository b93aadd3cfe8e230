//! Bytes → the NIfTI loader (`io::nifti::read_bytes`, the code `read` uses for files).
//!
//! Each input is read as given (raw `.nii`, or `.nii.gz` when it starts with the gzip
//! magic) and, when it is not gzip already, also gzip-wrapped, so the mutator's header
//! and data changes reach the `.gz` path (deflate-ratio bound, growing buffer, trailer
//! check) too. Any result is fine; a panic, an abort, a timeout or an allocation over
//! `-malloc_limit_mb` is a finding.
#![no_main]

use libfuzzer_sys::fuzz_target;
use medsurf::io::nifti;
use std::io::Write;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = nifti::read_bytes(Path::new("fuzz.nii"), data);
    if !(data.len() >= 2 && data[0] == 0x1f && data[1] == 0x8b) {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(data).expect("in-memory write");
        let gz = gz.finish().expect("in-memory write");
        let _ = nifti::read_bytes(Path::new("fuzz.nii.gz"), &gz);
    }
});
