//! One series' files → its volumes, and what is left out: localizers (ImageType
//! LOCALIZER, or an orientation other than the stack's), copies of the same image, and
//! several images per position split into volumes by EchoNumbers /
//! TemporalPositionIdentifier / AcquisitionNumber. The rules are in the module docs of
//! [`super`] ("Localizers, copies, echoes").

use super::stack::same_iop;
use super::util::{opt_f64s, opt_str, req_f64s, tag_name};
use super::{Header, LeftOut};
use crate::error::{Error, Result};
use dicom_core::Tag;
use dicom_dictionary_std::tags;
use dicom_object::DefaultDicomObject;
use glam::DVec3;

/// A file of a series with its header.
pub(super) type Entry = (Header, DefaultDicomObject);

/// The volumes of one image series and what was left out.
pub(super) struct SeriesPlan {
    /// The volumes (at least one unless `no_stack` is set).
    pub volumes: Vec<VolumePlan>,
    /// Files left out, one entry per reason.
    pub left_out: Vec<LeftOut>,
    /// Why the series holds no volume (every file a localizer, or no dominant stack).
    pub no_stack: Option<String>,
    /// The tags that split the volumes (empty for one volume).
    pub split_by: Vec<&'static str>,
}

/// One volume: the files of one stack.
pub(super) struct VolumePlan {
    /// What tells it apart (e.g. `EchoNumbers 2`); empty for a series of one volume.
    pub key: String,
    /// Its files.
    pub files: Vec<Entry>,
}

/// The tags that can split images at one position into volumes, in the order tried.
const SPLIT_TAGS: [(Tag, &str); 3] = [
    (tags::ECHO_NUMBERS, "EchoNumbers"),
    (
        tags::TEMPORAL_POSITION_IDENTIFIER,
        "TemporalPositionIdentifier",
    ),
    (tags::ACQUISITION_NUMBER, "AcquisitionNumber"),
];

fn name(e: &Entry) -> String {
    e.0.path.display().to_string()
}

fn is_localizer(o: &DefaultDicomObject) -> bool {
    opt_str(o, tags::IMAGE_TYPE).is_some_and(|t| {
        t.split('\\')
            .any(|v| v.trim().eq_ignore_ascii_case("LOCALIZER"))
    })
}

/// Splits the files of one image series (see the module docs).
pub(super) fn plan_series(files: Vec<Entry>) -> Result<SeriesPlan> {
    let mut left_out = Vec::new();
    let (loc, rest): (Vec<Entry>, Vec<Entry>) = files.into_iter().partition(|e| is_localizer(&e.1));
    if !loc.is_empty() {
        left_out.push(LeftOut {
            reason: "localizer (ImageType holds LOCALIZER)".into(),
            files: loc.iter().map(name).collect(),
        });
    }
    // Orientation groups; the largest is the stack.
    let mut groups: Vec<(Vec<f64>, Vec<Entry>)> = Vec::new();
    for e in rest {
        let iop = req_f64s(&e.0.path, &e.1, tags::IMAGE_ORIENTATION_PATIENT, 6)?;
        match groups.iter_mut().find(|g| same_iop(&g.0, &iop)) {
            Some(g) => g.1.push(e),
            None => groups.push((iop, vec![e])),
        }
    }
    groups.sort_by_key(|g| std::cmp::Reverse(g.1.len()));
    let empty = |left_out, why: String| SeriesPlan {
        volumes: Vec::new(),
        left_out,
        no_stack: Some(why),
        split_by: Vec::new(),
    };
    if groups.is_empty() {
        return Ok(empty(left_out, "every file is a localizer".into()));
    }
    if groups.len() > 1 && groups[0].1.len() == groups[1].1.len() {
        let sizes: Vec<String> = groups.iter().map(|g| g.1.len().to_string()).collect();
        let why = format!(
            "slices in {} orientations ({} files) and none holds more slices than the others: \
             a localizer, or several stacks",
            groups.len(),
            sizes.join(" + ")
        );
        let mut lo = left_out;
        lo.push(LeftOut {
            reason: why.clone(),
            files: groups.iter().flat_map(|g| g.1.iter().map(name)).collect(),
        });
        return Ok(empty(lo, why));
    }
    let mut groups = groups.into_iter();
    let (iop, stack) = groups.next().expect("non-empty");
    for (other, g) in groups {
        left_out.push(LeftOut {
            reason: format!(
                "ImageOrientationPatient {} differs from the stack's {} ({} slices): a \
                 localizer / scout or another stack",
                fmt_iop(&other),
                fmt_iop(&iop),
                stack.len()
            ),
            files: g.iter().map(name).collect(),
        });
    }
    let (volumes, split_by) = split_positions(stack, &iop, &mut left_out)?;
    Ok(SeriesPlan {
        volumes,
        left_out,
        no_stack: None,
        split_by,
    })
}

fn fmt_iop(v: &[f64]) -> String {
    let s: Vec<String> = v.iter().map(|x| format!("{x:.3}")).collect();
    format!("[{}]", s.join(", "))
}

/// Position of each file along the normal (IPP · n).
fn positions(stack: &[Entry], normal: DVec3) -> Result<Vec<f64>> {
    stack
        .iter()
        .map(|e| {
            let p = req_f64s(&e.0.path, &e.1, tags::IMAGE_POSITION_PATIENT, 3)?;
            Ok(DVec3::new(p[0], p[1], p[2]).dot(normal))
        })
        .collect()
}

/// Groups of indices (into `d`) at the same position: sorted by position, neighbours
/// closer than `tol` share a group.
fn same_position(d: &[f64], tol: f64) -> Vec<Vec<usize>> {
    let mut idx: Vec<usize> = (0..d.len()).collect();
    idx.sort_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
    let mut out: Vec<Vec<usize>> = Vec::new();
    for i in idx {
        match out.last_mut() {
            Some(g) if d[i] - d[*g.last().expect("non-empty")] < tol => g.push(i),
            _ => out.push(vec![i]),
        }
    }
    out
}

/// A sort key of one header value: absent, then numbers by value, then text.
type ValueKey = (u8, f64, String);

/// A sort key for a header value: numbers by value, then text.
fn value_key(v: &Option<String>) -> ValueKey {
    match v {
        None => (0, 0.0, String::new()),
        Some(s) => match s.trim().parse::<f64>() {
            Ok(x) => (1, x, String::new()),
            Err(_) => (2, 0.0, s.clone()),
        },
    }
}

/// The stack's files as volumes: one when no two files share a position; else copies of
/// the same image (same SOPInstanceUID) left out, and the rest split by the first
/// combination of [`SPLIT_TAGS`] under which no volume holds two files at one position.
fn split_positions(
    stack: Vec<Entry>,
    iop: &[f64],
    left_out: &mut Vec<LeftOut>,
) -> Result<(Vec<VolumePlan>, Vec<&'static str>)> {
    let row = DVec3::new(iop[0], iop[1], iop[2]);
    let col = DVec3::new(iop[3], iop[4], iop[5]);
    let normal = row.cross(col).normalize_or_zero();
    // Same position: closer than 1e-3 × the pixel spacing (as the stack's duplicate check).
    let px = opt_f64s(&stack[0].0.path, &stack[0].1, tags::PIXEL_SPACING)?
        .filter(|v| v.len() == 2)
        .map_or(1.0, |v| v[0].min(v[1]));
    let tol = 1e-3 * px.max(1e-3);
    let d = positions(&stack, normal)?;
    let groups = same_position(&d, tol);
    if groups.iter().all(|g| g.len() == 1) {
        return Ok((
            vec![VolumePlan {
                key: String::new(),
                files: stack,
            }],
            Vec::new(),
        ));
    }
    // Copies: the same SOPInstanceUID twice at one position.
    let sop = |i: usize| opt_str(&stack[i].1, tags::SOP_INSTANCE_UID);
    let mut drop = vec![false; stack.len()];
    let mut copies = Vec::new();
    for g in &groups {
        for (a, &i) in g.iter().enumerate() {
            let Some(u) = sop(i) else { continue };
            if let Some(&j) = g[..a]
                .iter()
                .find(|&&j| !drop[j] && sop(j).as_deref() == Some(&u))
            {
                drop[i] = true;
                copies.push(format!("{} (copy of {})", name(&stack[i]), name(&stack[j])));
            }
        }
    }
    if !copies.is_empty() {
        left_out.push(LeftOut {
            reason: "the same image stored twice (same SOPInstanceUID at the same position)".into(),
            files: copies,
        });
    }
    let keep: Vec<usize> = (0..stack.len()).filter(|&i| !drop[i]).collect();
    let groups: Vec<Vec<usize>> = groups
        .into_iter()
        .map(|g| g.into_iter().filter(|&i| !drop[i]).collect::<Vec<_>>())
        .filter(|g| !g.is_empty())
        .collect();
    let take = |stack: Vec<Entry>, parts: Vec<(String, Vec<usize>)>| {
        let mut slots: Vec<Option<Entry>> = stack.into_iter().map(Some).collect();
        parts
            .into_iter()
            .map(|(key, idx)| VolumePlan {
                key,
                files: idx
                    .into_iter()
                    .map(|i| slots[i].take().expect("each file in one volume"))
                    .collect(),
            })
            .collect::<Vec<_>>()
    };
    if groups.iter().all(|g| g.len() == 1) {
        return Ok((take(stack, vec![(String::new(), keep)]), Vec::new()));
    }
    let values: Vec<[Option<String>; 3]> = stack
        .iter()
        .map(|e| SPLIT_TAGS.map(|(t, _)| opt_str(&e.1, t)))
        .collect();
    let combos: [&[usize]; 7] = [&[0], &[1], &[2], &[0, 1], &[0, 2], &[1, 2], &[0, 1, 2]];
    for combo in combos {
        // Each tag of the combination must take more than one value in the stack.
        if combo
            .iter()
            .any(|&t| keep.iter().all(|&i| values[i][t] == values[keep[0]][t]))
        {
            continue;
        }
        let vkey = |i: usize| -> Vec<ValueKey> {
            combo.iter().map(|&t| value_key(&values[i][t])).collect()
        };
        let mut parts: Vec<(Vec<ValueKey>, Vec<usize>)> = Vec::new();
        for &i in &keep {
            let k = vkey(i);
            match parts.iter_mut().find(|p| p.0 == k) {
                Some(p) => p.1.push(i),
                None => parts.push((k, vec![i])),
            }
        }
        let separates = groups.iter().all(|g| {
            let ks: Vec<_> = g.iter().map(|&i| vkey(i)).collect();
            (0..ks.len()).all(|a| (a + 1..ks.len()).all(|b| ks[a] != ks[b]))
        });
        if !separates {
            continue;
        }
        parts.sort_by(|a, b| {
            a.0.iter()
                .zip(&b.0)
                .map(|(x, y)| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)).then(x.2.cmp(&y.2)))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let named: Vec<(String, Vec<usize>)> = parts
            .into_iter()
            .map(|(_, idx)| {
                let i = idx[0];
                let key = combo
                    .iter()
                    .map(|&t| {
                        format!(
                            "{} {}",
                            SPLIT_TAGS[t].1,
                            values[i][t].as_deref().unwrap_or("(absent)")
                        )
                    })
                    .collect::<Vec<_>>()
                    .join(", ");
                (key, idx)
            })
            .collect();
        let by = combo.iter().map(|&t| SPLIT_TAGS[t].1).collect();
        return Ok((take(stack, named), by));
    }
    // Not separable: name two files at one position.
    let g = groups
        .iter()
        .find(|g| g.len() > 1)
        .expect("a shared position");
    let (a, b) = (&stack[g[0]], &stack[g[1]]);
    let p = req_f64s(&b.0.path, &b.1, tags::IMAGE_POSITION_PATIENT, 3)?;
    Err(Error::header(
        &b.0.path,
        tag_name(tags::IMAGE_POSITION_PATIENT),
        format!(
            "duplicate slice position {p:?}: same as {} (distance along the normal {:.6} mm), \
             and neither EchoNumbers, TemporalPositionIdentifier nor AcquisitionNumber (nor a \
             combination) tells them apart",
            name(a),
            (d[g[1]] - d[g[0]]).abs()
        ),
    ))
}
