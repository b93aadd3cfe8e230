//! Small shared helpers: element access with errors naming file and tag, DS formatting,
//! UID generation, CIELab ↔ sRGB.

use crate::error::{Error, Result};
use dicom_core::header::HasLength;
use dicom_core::Tag;
use dicom_object::InMemDicomObject;
use std::path::Path;

/// Human-readable tag name with its (gggg,eeee) number, for messages.
pub(crate) fn tag_name(tag: Tag) -> String {
    use dicom_core::dictionary::DataDictionary;
    let name = dicom_dictionary_std::StandardDataDictionary
        .by_tag(tag)
        .map(|e| e.alias.to_string())
        .unwrap_or_else(|| "tag".to_string());
    format!("{name} ({:04X},{:04X})", tag.group(), tag.element())
}

/// Element as a trimmed string, `None` when absent or empty.
pub(crate) fn opt_str(obj: &InMemDicomObject, tag: Tag) -> Option<String> {
    let e = obj.element_opt(tag).ok().flatten()?;
    let s = e.to_str().ok()?;
    let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
    if s.is_empty() {
        None
    } else {
        Some(s.to_string())
    }
}

/// Element as f64 values; `Ok(None)` when absent, an error when unparsable.
pub(crate) fn opt_f64s(path: &Path, obj: &InMemDicomObject, tag: Tag) -> Result<Option<Vec<f64>>> {
    let Some(e) = obj.element_opt(tag).ok().flatten() else {
        return Ok(None);
    };
    if e.is_empty() {
        return Ok(None);
    }
    let v = e
        .to_multi_float64()
        .map_err(|err| Error::header(path, tag_name(tag), format!("not numeric: {err}")))?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err(Error::header(
            path,
            tag_name(tag),
            format!("non-finite value in {v:?}"),
        ));
    }
    Ok(Some(v))
}

/// Required element with exactly `n` f64 values.
pub(crate) fn req_f64s(
    path: &Path,
    obj: &InMemDicomObject,
    tag: Tag,
    n: usize,
) -> Result<Vec<f64>> {
    match opt_f64s(path, obj, tag)? {
        Some(v) if v.len() == n => Ok(v),
        Some(v) => Err(Error::header(
            path,
            tag_name(tag),
            format!("expected {n} values, found {}: {v:?}", v.len()),
        )),
        None => Err(Error::header(path, tag_name(tag), "missing (required)")),
    }
}

/// Optional single f64.
pub(crate) fn opt_f64(path: &Path, obj: &InMemDicomObject, tag: Tag) -> Result<Option<f64>> {
    Ok(opt_f64s(path, obj, tag)?.and_then(|v| v.first().copied()))
}

/// Element as an unsigned integer; `Ok(None)` when absent.
pub(crate) fn opt_uint(path: &Path, obj: &InMemDicomObject, tag: Tag) -> Result<Option<u64>> {
    let Some(e) = obj.element_opt(tag).ok().flatten() else {
        return Ok(None);
    };
    if e.is_empty() {
        return Ok(None);
    }
    e.to_int::<u64>().map(Some).map_err(|err| {
        Error::header(
            path,
            tag_name(tag),
            format!("not an unsigned integer: {err}"),
        )
    })
}

/// Required unsigned integer.
pub(crate) fn req_uint(path: &Path, obj: &InMemDicomObject, tag: Tag) -> Result<u64> {
    opt_uint(path, obj, tag)?
        .ok_or_else(|| Error::header(path, tag_name(tag), "missing (required)"))
}

/// Sequence items (empty when absent).
pub(crate) fn items(obj: &InMemDicomObject, tag: Tag) -> &[InMemDicomObject] {
    obj.element_opt(tag)
        .ok()
        .flatten()
        .and_then(|e| e.items())
        .unwrap_or(&[])
}

/// The first item of sequence `tag`, if any.
pub(crate) fn seq_item(obj: &InMemDicomObject, tag: Tag) -> Option<&InMemDicomObject> {
    items(obj, tag).first()
}

/// A functional group macro (PS3.3 C.7.6.16): the first item of sequence `outer` in the
/// per-frame item `frame`, else in the shared item.
pub(crate) fn functional<'a>(
    frame: Option<&'a InMemDicomObject>,
    shared: Option<&'a InMemDicomObject>,
    outer: Tag,
) -> Option<&'a InMemDicomObject> {
    frame
        .and_then(|f| seq_item(f, outer))
        .or_else(|| shared.and_then(|s| seq_item(s, outer)))
}

/// Formats a decimal string (DS) value in at most 16 characters with as many
/// significant digits as fit.
pub(crate) fn ds(v: f64) -> String {
    let v = if v == 0.0 { 0.0 } else { v }; // no "-0"
    for decimals in (0..=14).rev() {
        let s = format!("{v:.decimals$}");
        let s = if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        };
        if s.len() <= 16 {
            return if s == "-0" { "0".into() } else { s };
        }
    }
    format!("{v:.6e}")
}

/// Several DS values joined by `\`.
pub(crate) fn ds_multi(v: &[f64]) -> String {
    v.iter().map(|&x| ds(x)).collect::<Vec<_>>().join("\\")
}

/// A fresh UID under the `2.25.` root (a 128-bit number made from the clock, the
/// process id and a counter, hashed).
pub fn new_uid() -> String {
    use std::collections::hash_map::RandomState;
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let mut parts = [0u64; 2];
    for (i, p) in parts.iter_mut().enumerate() {
        let mut h = RandomState::new().build_hasher();
        h.write_u128(t);
        h.write_u32(std::process::id());
        h.write_u64(n);
        h.write_usize(i);
        *p = h.finish();
    }
    let v = ((parts[0] as u128) << 64 | parts[1] as u128) >> 1; // < 2^127, no leading zero issue
    format!("2.25.{v}")
}

const D65: [f64; 3] = [0.95047, 1.0, 1.08883];

/// DICOM PCS-Lab (L* 0..100 → 0..65535, a*, b* −128..127 → 0..65535) to sRGB in [0, 1]
/// (D65 white, sRGB transfer curve), as highdicom and dcmqi convert.
pub fn cielab_to_rgb(lab: [u16; 3]) -> [f32; 3] {
    let l = lab[0] as f64 * 100.0 / 65535.0;
    let a = lab[1] as f64 * 255.0 / 65535.0 - 128.0;
    let b = lab[2] as f64 * 255.0 / 65535.0 - 128.0;
    let fy = (l + 16.0) / 116.0;
    let fx = fy + a / 500.0;
    let fz = fy - b / 200.0;
    let finv = |t: f64| {
        if t > 6.0 / 29.0 {
            t * t * t
        } else {
            3.0 * (6.0f64 / 29.0).powi(2) * (t - 4.0 / 29.0)
        }
    };
    let (x, y, z) = (finv(fx) * D65[0], finv(fy) * D65[1], finv(fz) * D65[2]);
    let r = 3.2404542 * x - 1.5371385 * y - 0.4985314 * z;
    let g = -0.969266 * x + 1.8760108 * y + 0.041556 * z;
    let bl = 0.0556434 * x - 0.2040259 * y + 1.0572252 * z;
    let gamma = |c: f64| {
        let c = if c <= 0.0031308 {
            12.92 * c
        } else {
            1.055 * c.powf(1.0 / 2.4) - 0.055
        };
        c.clamp(0.0, 1.0) as f32
    };
    [gamma(r), gamma(g), gamma(bl)]
}

/// sRGB in [0, 1] to DICOM PCS-Lab (inverse of [`cielab_to_rgb`]).
pub fn rgb_to_cielab(rgb: [f32; 3]) -> [u16; 3] {
    let lin = |c: f32| {
        let c = (c as f64).clamp(0.0, 1.0);
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(rgb[0]), lin(rgb[1]), lin(rgb[2]));
    let x = 0.4124564 * r + 0.3575761 * g + 0.1804375 * b;
    let y = 0.2126729 * r + 0.7151522 * g + 0.072175 * b;
    let z = 0.0193339 * r + 0.119192 * g + 0.9503041 * b;
    let f = |t: f64| {
        if t > (6.0f64 / 29.0).powi(3) {
            t.cbrt()
        } else {
            t / (3.0 * (6.0f64 / 29.0).powi(2)) + 4.0 / 29.0
        }
    };
    let (fx, fy, fz) = (f(x / D65[0]), f(y / D65[1]), f(z / D65[2]));
    let l = 116.0 * fy - 16.0;
    let a = 500.0 * (fx - fy);
    let bb = 200.0 * (fy - fz);
    let q = |v: f64| v.round().clamp(0.0, 65535.0) as u16;
    [
        q(l * 65535.0 / 100.0),
        q((a + 128.0) * 65535.0 / 255.0),
        q((bb + 128.0) * 65535.0 / 255.0),
    ]
}
