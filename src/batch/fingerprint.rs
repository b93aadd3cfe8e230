//! Input fingerprints for resuming: a case is skipped when its report records the same
//! fingerprint and the same effective configuration.
//!
//! A file's fingerprint is its size and modification time (ns since the epoch); a
//! folder's is the count, total size and latest modification time of the files under
//! it plus an FNV-1a hash of their sorted relative paths (so a renamed, added or removed
//! slice changes it). A built-in phantom's is its name and the medsurf version; a
//! phantom `.toml` file's is the file's.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What identifies an input's content without reading it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// Files (1 for a file).
    pub files: u64,
    /// Total bytes.
    pub bytes: u64,
    /// Latest modification time, ns since the Unix epoch.
    pub mtime_ns: u128,
    /// FNV-1a (64-bit) of the sorted relative paths (folders), or of the phantom name.
    pub names_hash: u64,
}

fn fnv1a(h: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(h, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

fn file_stat(p: &Path) -> Result<(u64, u128)> {
    let m = std::fs::metadata(p).map_err(|e| Error::io(p, e))?;
    let t = m
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    Ok((m.len(), t))
}

/// Fingerprints an input as `pipeline::load_input` takes it.
pub fn fingerprint(input: &str) -> Result<Fingerprint> {
    if let Some(name) = input.strip_prefix("phantom:") {
        if name.ends_with(".toml") {
            return fingerprint(name);
        }
        let tag = format!("{name}@{}", env!("CARGO_PKG_VERSION"));
        return Ok(Fingerprint {
            files: 0,
            bytes: 0,
            mtime_ns: 0,
            names_hash: fnv1a(FNV_OFFSET, tag.as_bytes()),
        });
    }
    let p = Path::new(input);
    if p.is_dir() {
        let mut files = Vec::new();
        list(p, p, &mut files)?;
        files.sort();
        let mut f = Fingerprint {
            files: files.len() as u64,
            bytes: 0,
            mtime_ns: 0,
            names_hash: FNV_OFFSET,
        };
        for rel in &files {
            let (len, t) = file_stat(&p.join(rel))?;
            f.bytes += len;
            f.mtime_ns = f.mtime_ns.max(t);
            f.names_hash = fnv1a(fnv1a(f.names_hash, rel.as_bytes()), b"\0");
        }
        Ok(f)
    } else {
        let (bytes, mtime_ns) = file_stat(p)?;
        Ok(Fingerprint {
            files: 1,
            bytes,
            mtime_ns,
            names_hash: 0,
        })
    }
}

fn list(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        if p.is_dir() {
            list(root, &p, out)?;
        } else {
            let rel = p.strip_prefix(root).unwrap_or(&p);
            out.push(rel.to_string_lossy().into_owned());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changes_with_content_and_names() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("a"), b"123").unwrap();
        let dir = d.path().display().to_string();
        let f0 = fingerprint(&dir).unwrap();
        assert_eq!(f0, fingerprint(&dir).unwrap());
        std::fs::rename(d.path().join("a"), d.path().join("b")).unwrap();
        let f1 = fingerprint(&dir).unwrap();
        assert_ne!(f0.names_hash, f1.names_hash);
        std::fs::write(d.path().join("b"), b"1234").unwrap();
        assert_ne!(f1, fingerprint(&dir).unwrap());
        assert_ne!(
            fingerprint("phantom:sphere").unwrap(),
            fingerprint("phantom:torus").unwrap()
        );
    }
}
