//! Memory planning: how much a case needs, estimated from its header alone, and how much
//! the machine has, so `--jobs N` never runs more cases at once than fit.
//!
//! Estimate = voxels × ([`BYTES_PER_VOXEL`] + stored sample size) + [`BASE_BYTES`]. The
//! per-voxel figure covers the u16 label map, a per-label u8 mask, the extractor's
//! per-slab tables and the meshes of a typical segmentation. Measured: `medsurf run
//! --preset raw` on blobs-256 (16.8 M uint8 voxels, 4 labels) peaks at 153 MB RSS, about
//! 9.1 B/voxel all included (docs/batch.md); 12 B + the sample size leaves headroom for
//! smoothing and decimation. An input whose
//! header cannot be read is estimated at [`BASE_BYTES`]: its load fails early anyway.

use crate::error::Result;
use std::path::Path;

/// Bytes per voxel a running case holds at its peak, beside the raw sample buffer.
pub const BYTES_PER_VOXEL: u64 = 12;

/// Fixed overhead per case (thread stacks, tables, buffers).
pub const BASE_BYTES: u64 = 64 << 20;

/// Voxels and stored bytes per voxel of an input, from its header only.
pub fn probe_voxels(input: &str) -> Result<(u64, u64)> {
    if let Some(name) = input.strip_prefix("phantom:") {
        let ph = crate::phantom::load(name)?;
        return Ok((ph.grid.len() as u64, 2));
    }
    let p = Path::new(input);
    if crate::io::is_nifti_name(p) {
        let pr = crate::io::nifti::probe(p)?;
        let v = pr.dims.iter().map(|&d| d as u64).product();
        Ok((v, pr.sample_bytes as u64))
    } else {
        let pr = crate::io::dicom::probe(p)?;
        Ok((pr.voxels, 2))
    }
}

/// Estimated peak bytes of one case.
pub fn estimate_bytes(input: &str) -> u64 {
    match probe_voxels(input) {
        Ok((v, s)) => v
            .saturating_mul(BYTES_PER_VOXEL + s)
            .saturating_add(BASE_BYTES),
        Err(_) => BASE_BYTES,
    }
}

/// Memory available for the set: `MemAvailable` of /proc/meminfo × 0.8 (Linux), else
/// 4 GiB.
pub fn available_bytes() -> u64 {
    let from_proc = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find(|l| l.starts_with("MemAvailable:"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<u64>().ok())
    });
    match from_proc {
        Some(kb) => kb * 1024 / 10 * 8,
        None => 4 << 30,
    }
}

/// Parses a memory size: `512M`, `8G`, `2048` (MiB), `1.5G`.
pub fn parse_size(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let (num, mul) = match t.chars().last().map(|c| c.to_ascii_uppercase()) {
        Some('G') => (&t[..t.len() - 1], (1u64 << 30) as f64),
        Some('M') => (&t[..t.len() - 1], (1u64 << 20) as f64),
        Some('K') => (&t[..t.len() - 1], 1024.0),
        _ => (t, (1u64 << 20) as f64),
    };
    match num.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok((v * mul) as u64),
        _ => Err(format!(
            "--max-memory {s}: expected a size such as 512M or 8G"
        )),
    }
}

/// Admission control: cases start in order while the sum of the estimates of running
/// cases stays within the budget; a case larger than the whole budget runs alone.
#[derive(Debug)]
pub struct Budget {
    total: u64,
    state: std::sync::Mutex<(u64, usize)>,
    cv: std::sync::Condvar,
}

impl Budget {
    /// A budget of `total` bytes.
    pub fn new(total: u64) -> Budget {
        Budget {
            total,
            state: std::sync::Mutex::new((0, 0)),
            cv: std::sync::Condvar::new(),
        }
    }

    /// Blocks until `bytes` fit (or nothing else runs), then reserves them.
    pub fn acquire(&self, bytes: u64) {
        let mut s = self.state.lock().expect("budget lock");
        while s.1 > 0 && s.0.saturating_add(bytes) > self.total {
            s = self.cv.wait(s).expect("budget lock");
        }
        s.0 = s.0.saturating_add(bytes);
        s.1 += 1;
    }

    /// Releases a reservation made by [`Budget::acquire`].
    pub fn release(&self, bytes: u64) {
        let mut s = self.state.lock().expect("budget lock");
        s.0 = s.0.saturating_sub(bytes);
        s.1 -= 1;
        self.cv.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert_eq!(parse_size("8G").unwrap(), 8 << 30);
        assert_eq!(parse_size("512m").unwrap(), 512 << 20);
        assert_eq!(parse_size("100").unwrap(), 100 << 20);
        assert!(parse_size("lots").is_err());
        assert!(parse_size("-1G").is_err());
    }

    #[test]
    fn budget_admits_one_oversized_case_alone() {
        let b = std::sync::Arc::new(Budget::new(100));
        b.acquire(500); // alone: admitted
        let b2 = b.clone();
        let t = std::thread::spawn(move || {
            b2.acquire(10);
            b2.release(10);
        });
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(
            !t.is_finished(),
            "second case must wait for the oversized one"
        );
        b.release(500);
        t.join().unwrap();
    }
}
