//! Manifests: a CSV or TOML file listing the cases of a set.
//!
//! CSV (RFC 4180 quoting), a header row naming the columns, `id` and `input` required,
//! `labels` (label names file), `preset` and `overrides` optional. `overrides` holds the
//! body of a TOML inline table of `RunOptions` fields, e.g.
//! `"smooth = 'none', keep = 'largest'"`. TOML: an array of tables `[[case]]` with the
//! same keys, `overrides` a table. Relative paths are taken from the manifest's folder;
//! `phantom:NAME` inputs are kept as they are. Empty cells mean "not given".

use super::case::{dedupe_ids, sanitize_id, Case};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Reads a `.csv` or `.toml` manifest.
pub fn read_manifest(path: &Path) -> Result<Vec<Case>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let base = path.parent().unwrap_or(Path::new("")).to_path_buf();
    let lower = path.to_string_lossy().to_ascii_lowercase();
    let mut cases = if lower.ends_with(".toml") {
        parse_toml(path, &text, &base)?
    } else {
        parse_csv(path, &text, &base)?
    };
    if cases.is_empty() {
        return Err(Error::format(path, "the manifest lists no case"));
    }
    dedupe_ids(&mut cases);
    Ok(cases)
}

fn resolve(base: &Path, p: &str) -> String {
    if p.starts_with("phantom:") || Path::new(p).is_absolute() {
        p.to_string()
    } else {
        base.join(p).display().to_string()
    }
}

fn parse_overrides(path: &Path, row: usize, s: &str) -> Result<toml::Table> {
    let doc = format!("o = {{ {s} }}");
    let mut t: toml::Table = toml::from_str(&doc).map_err(|e| {
        Error::format(
            path,
            format!("row {row}: column `overrides`: not a TOML inline table body ({e})"),
        )
    })?;
    match t.remove("o") {
        Some(toml::Value::Table(t)) => Ok(t),
        _ => unreachable!("the document is built with an inline table"),
    }
}

fn parse_csv(path: &Path, text: &str, base: &Path) -> Result<Vec<Case>> {
    let rows = csv_rows(path, text)?;
    let Some((header, body)) = rows.split_first() else {
        return Ok(Vec::new());
    };
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim().eq_ignore_ascii_case(name))
    };
    for h in header {
        let h = h.trim().to_ascii_lowercase();
        if !["id", "input", "labels", "preset", "overrides"].contains(&h.as_str()) {
            return Err(Error::format(
                path,
                format!(
                    "header: unknown column `{h}`; expected id, input, labels, preset, overrides"
                ),
            ));
        }
    }
    let (Some(ci), Some(cin)) = (col("id"), col("input")) else {
        return Err(Error::format(
            path,
            "header: the columns `id` and `input` are required",
        ));
    };
    let (cl, cp, co) = (col("labels"), col("preset"), col("overrides"));
    let mut out = Vec::new();
    for (n, r) in body.iter().enumerate() {
        let row = n + 2;
        if r.iter().all(|c| c.trim().is_empty()) {
            continue;
        }
        let get = |c: Option<usize>| {
            c.and_then(|c| r.get(c))
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
        };
        let id = get(Some(ci))
            .ok_or_else(|| Error::format(path, format!("row {row}: column `id` is empty")))?;
        let input = get(Some(cin))
            .ok_or_else(|| Error::format(path, format!("row {row}: column `input` is empty")))?;
        out.push(Case {
            id: sanitize_id(&id),
            input: resolve(base, &input),
            label_names: get(cl).map(|l| PathBuf::from(resolve(base, &l))),
            preset: get(cp).map(|p| resolve_preset(base, &p)),
            overrides: get(co)
                .map(|o| parse_overrides(path, row, &o))
                .transpose()?,
        });
    }
    Ok(out)
}

fn resolve_preset(base: &Path, p: &str) -> String {
    if p.ends_with(".toml") {
        resolve(base, p)
    } else {
        p.to_string()
    }
}

/// Splits CSV text into rows of cells (RFC 4180: `"` quotes, `""` inside quotes).
fn csv_rows(path: &Path, text: &str) -> Result<Vec<Vec<String>>> {
    let mut rows = Vec::new();
    let mut row = Vec::new();
    let mut cell = String::new();
    let mut quoted = false;
    let mut chars = text.chars().peekable();
    let mut line = 1;
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                chars.next();
                cell.push('"');
            }
            (true, '"') => quoted = false,
            (true, c) => {
                if c == '\n' {
                    line += 1;
                }
                cell.push(c)
            }
            (false, '"') if cell.is_empty() => quoted = true,
            (false, ',') => row.push(std::mem::take(&mut cell)),
            (false, '\r') => {}
            (false, '\n') => {
                line += 1;
                row.push(std::mem::take(&mut cell));
                rows.push(std::mem::take(&mut row));
            }
            (false, c) => cell.push(c),
        }
    }
    if quoted {
        return Err(Error::format(
            path,
            format!("line {line}: unterminated quoted cell"),
        ));
    }
    if !cell.is_empty() || !row.is_empty() {
        row.push(cell);
        rows.push(row);
    }
    Ok(rows)
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlManifest {
    case: Vec<TomlCase>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlCase {
    id: String,
    input: String,
    labels: Option<String>,
    preset: Option<String>,
    overrides: Option<toml::Table>,
}

fn parse_toml(path: &Path, text: &str, base: &Path) -> Result<Vec<Case>> {
    let m: TomlManifest =
        toml::from_str(text).map_err(|e| Error::format(path, format!("manifest: {e}")))?;
    Ok(m.case
        .into_iter()
        .map(|c| Case {
            id: sanitize_id(&c.id),
            input: resolve(base, &c.input),
            label_names: c.labels.map(|l| PathBuf::from(resolve(base, &l))),
            preset: c.preset.map(|p| resolve_preset(base, &p)),
            overrides: c.overrides,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_quotes_and_overrides() {
        let p = Path::new("/m/set.csv");
        let text = "id,input,preset,overrides\n\
                    a,a.nii.gz,,\n\
                    \"b,1\",phantom:sphere,raw,\"smooth = 'none', iterations = 3\"\n";
        let cases = parse_csv(p, text, Path::new("/m")).unwrap();
        assert_eq!(cases.len(), 2);
        assert_eq!(cases[0].input, "/m/a.nii.gz");
        assert_eq!(cases[0].preset, None);
        assert_eq!(cases[1].id, "b_1");
        assert_eq!(cases[1].input, "phantom:sphere");
        let o = cases[1].overrides.as_ref().unwrap();
        assert_eq!(o["smooth"].as_str(), Some("none"));
        assert_eq!(o["iterations"].as_integer(), Some(3));
    }

    #[test]
    fn csv_errors_name_row_and_column() {
        let p = Path::new("set.csv");
        let e = parse_csv(p, "id,input\nx,\n", Path::new("")).unwrap_err();
        assert!(e.to_string().contains("row 2") && e.to_string().contains("input"));
        let e = parse_csv(p, "id,path\n", Path::new("")).unwrap_err();
        assert!(e.to_string().contains("`path`"), "{e}");
        let e = parse_csv(p, "id,input,overrides\na,b,\"smooth = \"\n", Path::new(""));
        assert!(e.unwrap_err().to_string().contains("overrides"));
    }

    #[test]
    fn toml_manifest() {
        let p = Path::new("/m/set.toml");
        let text = "[[case]]\nid = 'x'\ninput = 'x.nii'\nlabels = 'names.txt'\n\
                    [case.overrides]\nkeep = 'largest'\n";
        let c = parse_toml(p, text, Path::new("/m")).unwrap();
        assert_eq!(c[0].label_names.as_deref(), Some(Path::new("/m/names.txt")));
        assert_eq!(
            c[0].overrides.as_ref().unwrap()["keep"].as_str(),
            Some("largest")
        );
        assert!(parse_toml(p, "[[case]]\nid='x'\n", Path::new("")).is_err());
    }
}
