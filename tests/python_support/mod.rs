//! Finding the Python interpreter that the real-client tests use.
//!
//! Python is `$MEDSURF_PYTHON`, else `.venv/bin/python` in the crate root (test.sh sets the
//! variable and installs the venv). When it is missing or cannot import the modules a test
//! needs, the test fails when `CI=true` and otherwise prints a note and passes unchecked.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The interpreter, when it can import every module in `modules`; `what` names the check
/// for the skip note.
pub fn python_with(modules: &[&str], what: &str) -> Option<PathBuf> {
    let skip = |msg: String| -> Option<PathBuf> {
        if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
            panic!("{msg} (CI=true, so this is a failure)");
        }
        eprintln!("note: {msg}");
        None
    };
    let py = match std::env::var_os("MEDSURF_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => {
            let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
            if !p.exists() {
                return skip(format!("skipping {what}: no MEDSURF_PYTHON and no {p:?}"));
            }
            p
        }
    };
    let import = format!("import {}", modules.join(", "));
    let ok = Command::new(&py)
        .args(["-c", &import])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        return skip(format!("skipping {what}: {py:?} cannot `{import}`"));
    }
    Some(py)
}
