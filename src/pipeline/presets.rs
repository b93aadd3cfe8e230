//! Presets: named stage lists (TOML files setting any [`RunOptions`] field). The
//! built-in ones live in `presets/` and are embedded in the binary; any `.toml` path
//! loads too. Command-line flags override a preset.

use super::RunOptions;
use crate::error::{Error, Result};

/// Built-in presets: `(name, TOML text)`. A preset sets any [`RunOptions`] field; flags on
/// the command line override it.
pub const PRESETS: &[(&str, &str)] = &[
    ("raw", include_str!("../../presets/raw.toml")),
    (
        "surgical-planning",
        include_str!("../../presets/surgical-planning.toml"),
    ),
    ("preview", include_str!("../../presets/preview.toml")),
    ("vessels", include_str!("../../presets/vessels.toml")),
];

/// The preset `run` uses when none is given (DESIGN.md).
pub const DEFAULT_PRESET: &str = "surgical-planning";

/// Loads a preset by built-in name or from a `.toml` path. The options are parsed, not
/// yet range-checked: [`RunOptions::validate`] does that (flags may still override them).
pub fn load_preset(name_or_path: &str) -> Result<RunOptions> {
    let (text, source) = match PRESETS.iter().find(|(n, _)| *n == name_or_path) {
        Some((_, t)) => (t.to_string(), format!("preset {name_or_path}")),
        None if name_or_path.ends_with(".toml") => (
            std::fs::read_to_string(name_or_path).map_err(|e| Error::io(name_or_path, e))?,
            name_or_path.to_string(),
        ),
        None => {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            return Err(Error::Usage(format!(
                "--preset {name_or_path}: unknown preset; built-in presets: {} (or a .toml file)",
                names.join(", ")
            )));
        }
    };
    toml::from_str(&text).map_err(|e| Error::Usage(format!("{source}: {e}")))
}
