//! One case of a set: what to read and how to configure it, before anything runs.

use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A case as discovered in a folder or listed in a manifest. Serialisable, so a case can
/// be handed to a worker of another process (the Python package's Dask tasks).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Case {
    /// Case id: the name of its output folder (letters, digits, `.`, `_`, `-`).
    pub id: String,
    /// Input as `pipeline::load_input` takes it: a path or `phantom:NAME`.
    pub input: String,
    /// Label names file (see [`read_label_names`]), when given.
    pub label_names: Option<PathBuf>,
    /// Preset replacing the batch's `--preset` for this case.
    pub preset: Option<String>,
    /// `RunOptions` fields overriding the preset for this case.
    pub overrides: Option<toml::Table>,
}

impl Case {
    /// A case reading `input` with the batch's configuration.
    pub fn new(id: String, input: String) -> Case {
        Case {
            id,
            input,
            label_names: None,
            preset: None,
            overrides: None,
        }
    }
}

/// Turns a name into a case id: characters other than letters, digits, `.`, `_` and `-`
/// become `_`; an empty or dot-only name becomes `case`.
pub fn sanitize_id(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.chars().all(|c| c == '.') {
        "case".into()
    } else {
        s
    }
}

/// Makes the ids of `cases` unique by appending `_2`, `_3`, … to repeats (in order).
pub fn dedupe_ids(cases: &mut [Case]) {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for c in cases.iter_mut() {
        let n = seen.entry(c.id.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            let mut k = *n;
            loop {
                let cand = format!("{}_{k}", c.id);
                if !seen.contains_key(&cand) {
                    seen.insert(cand.clone(), 1);
                    c.id = cand;
                    break;
                }
                k += 1;
            }
        }
    }
}

/// Reads a label names file: one label per line, `VALUE NAME`, `VALUE,NAME` or
/// `VALUE=NAME`; or an ITK-SNAP label description line (`VALUE R G B A VIS MSH "NAME"`),
/// where the quoted text is the name. Blank lines and `#` comments are skipped; label 0
/// (background) is ignored.
pub fn read_label_names(path: &Path) -> Result<BTreeMap<u16, String>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |what: &str| {
            Error::format(
                path,
                format!(
                    "line {}: {what}; expected `VALUE NAME` (e.g. `1 liver`)",
                    n + 1
                ),
            )
        };
        let split = line
            .find(|c: char| c.is_whitespace() || c == ',' || c == '=')
            .ok_or_else(|| bad("no name after the label value"))?;
        let value: u16 = line[..split]
            .parse()
            .map_err(|_| bad(&format!("label value `{}` is not 0..65535", &line[..split])))?;
        let rest = &line[split + 1..];
        let name = match (rest.find('"'), rest.rfind('"')) {
            (Some(a), Some(b)) if b > a => rest[a + 1..b].to_string(),
            _ => rest
                .trim_start_matches(|c: char| c.is_whitespace() || c == ',' || c == '=')
                .trim()
                .to_string(),
        };
        if name.is_empty() {
            return Err(bad("empty name"));
        }
        if value > 0 {
            out.insert(value, name);
        }
    }
    Ok(out)
}
