//! The XML PolyData reader: every layout VTK's XML writer produces — appended raw or
//! base64, inline binary (base64) or ascii, zlib-compressed or not, `UInt32` or `UInt64`
//! headers — parsed directly; anything else (other compressors, big-endian, several
//! pieces) is handed to vtkio's XML reader, whose panics become errors.

use super::{polys_to_triangles, space_from_text, to_attribute, Nums};
use crate::error::{Error, Result};
use crate::io::Space;
use crate::mesh::Mesh;
use glam::Vec3;
use std::path::Path;

fn xml_unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_string();
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        rest = &rest[i..];
        let Some(end) = rest.find(';') else { break };
        let ent = &rest[1..end];
        let c = match ent {
            "amp" => Some('&'),
            "lt" => Some('<'),
            "gt" => Some('>'),
            "quot" => Some('"'),
            "apos" => Some('\''),
            e if e.starts_with("#x") => u32::from_str_radix(&e[2..], 16)
                .ok()
                .and_then(char::from_u32),
            e if e.starts_with('#') => e[1..].parse().ok().and_then(char::from_u32),
            _ => None,
        };
        match c {
            Some(c) => {
                out.push(c);
                rest = &rest[end + 1..];
            }
            None => {
                out.push('&');
                rest = &rest[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

/// A parsed XML start tag.
struct Tag {
    name: String,
    attrs: Vec<(String, String)>,
    /// Byte offset just after `>`.
    end: usize,
    self_closing: bool,
    closing: bool,
}

impl Tag {
    fn get(&self, k: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(a, _)| a == k)
            .map(|(_, v)| v.as_str())
    }
}

/// Scans tags of `text` (no DTDs; comments and declarations skipped).
fn scan_tags(text: &str) -> Vec<Tag> {
    let mut tags = Vec::new();
    let mut i = 0;
    let b = text.as_bytes();
    while let Some(rel) = text[i..].find('<') {
        let s = i + rel;
        if text[s..].starts_with("<!--") {
            i = text[s..]
                .find("-->")
                .map(|e| s + e + 3)
                .unwrap_or(text.len());
            continue;
        }
        if text[s..].starts_with("<?") || text[s..].starts_with("<!") {
            i = text[s..].find('>').map(|e| s + e + 1).unwrap_or(text.len());
            continue;
        }
        // Find the closing '>' outside quotes.
        let mut j = s + 1;
        let mut quote = 0u8;
        while j < b.len() {
            let c = b[j];
            if quote != 0 {
                if c == quote {
                    quote = 0;
                }
            } else if c == b'"' || c == b'\'' {
                quote = c;
            } else if c == b'>' {
                break;
            }
            j += 1;
        }
        if j >= b.len() {
            break;
        }
        let inner = &text[s + 1..j];
        let closing = inner.starts_with('/');
        let self_closing = inner.ends_with('/');
        let inner = inner.trim_start_matches('/').trim_end_matches('/');
        let name_end = inner
            .find(|c: char| c.is_whitespace())
            .unwrap_or(inner.len());
        let name = inner[..name_end].to_string();
        let mut attrs = Vec::new();
        let mut rest = &inner[name_end..];
        while let Some(eq) = rest.find('=') {
            let key = rest[..eq].trim().to_string();
            let after = rest[eq + 1..].trim_start();
            let Some(q) = after.chars().next().filter(|c| *c == '"' || *c == '\'') else {
                break;
            };
            let Some(close) = after[1..].find(q) else {
                break;
            };
            attrs.push((key, xml_unescape(&after[1..1 + close])));
            rest = &after[close + 2..];
        }
        tags.push(Tag {
            name,
            attrs,
            end: j + 1,
            self_closing,
            closing,
        });
        i = j + 1;
    }
    tags
}

/// Where an array sits in the PolyData structure.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    Points,
    Polys,
    PointData,
    CellData,
    FieldData,
    Other,
}

struct ArrayDesc {
    section: Section,
    name: String,
    vtk_type: String,
    ncomp: usize,
    /// Appended offset, or `None` for inline ascii.
    offset: Option<usize>,
    /// Inline text: ascii numbers, or base64 when `binary`.
    ascii: String,
    /// Inline `format="binary"` (base64).
    binary: bool,
}

/// Why our own parser stopped: a layout it hands over to vtkio, or an error in the file.
enum Fail {
    Unsupported(String),
    Bad(Error),
}

impl From<Error> for Fail {
    fn from(e: Error) -> Self {
        Fail::Bad(e)
    }
}

type Step<T> = std::result::Result<T, Fail>;

/// Reads a `.vtp` file: the mesh in the file's frame, and that frame.
pub(crate) fn read_vtp(path: &Path) -> Result<(Mesh, Space)> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    match parse_vtp(path, &data) {
        Ok(r) => Ok(r),
        Err(Fail::Bad(e)) => Err(e),
        Err(Fail::Unsupported(why)) => {
            // vtkio panics on some malformed or unusual files: a panic is an error here.
            let imported = std::panic::catch_unwind(|| vtkio::Vtk::import(path)).map_err(|_| {
                Error::format(path, format!("{why}; vtkio's XML reader failed too"))
            })?;
            let vtk = imported.map_err(|e| {
                Error::format(path, format!("{why}; vtkio's XML reader failed too: {e}"))
            })?;
            let space = space_from_text(&String::from_utf8_lossy(&data[..data.len().min(4096)]))
                .unwrap_or(Space::Lps);
            Ok((super::legacy::from_vtkio(path, vtk)?, space))
        }
    }
}

/// Our own parser: the XML part's tags, the file header, where the appended data starts,
/// the arrays, then the geometry and the attributes.
fn parse_vtp(path: &Path, data: &[u8]) -> Step<(Mesh, Space)> {
    // XML part: everything before the raw appended data.
    let app_tag = find_bytes(data, b"<AppendedData");
    let xml_end = app_tag.unwrap_or(data.len());
    let Ok(xml) = std::str::from_utf8(&data[..xml_end]) else {
        return Err(Error::format(path, "XML header is not UTF-8").into());
    };
    let tags = scan_tags(xml);
    let (header64, compressed) = file_header(path, &tags)?;
    let (app_start, app_b64) = appended_start(path, data, app_tag)?;
    let (arrays, piece) = collect_arrays(path, xml, &tags)?;
    let dec = Decoder {
        path,
        data,
        header64,
        compressed,
        app_start,
        app_b64,
        offsets: arrays.iter().filter_map(|a| a.offset).collect(),
    };
    let (mut mesh, space) = read_geometry(&dec, &arrays, piece)?;
    read_attributes(&dec, &arrays, piece, &mut mesh)?;
    let space = space.or_else(|| space_from_text(xml)).unwrap_or(Space::Lps);
    Ok((mesh, space))
}

/// `<VTKFile>`: PolyData, little-endian; returns (`UInt64` headers, zlib-compressed).
fn file_header(path: &Path, tags: &[Tag]) -> Step<(bool, bool)> {
    let bad = |m: String| Fail::Bad(Error::format(path, m));
    let Some(root) = tags.iter().find(|t| t.name == "VTKFile" && !t.closing) else {
        return Err(bad("not a VTK XML file (no <VTKFile>)".into()));
    };
    if root.get("type") != Some("PolyData") {
        return Err(bad(format!(
            "VTK XML type is {:?}, expected PolyData",
            root.get("type").unwrap_or("?")
        )));
    }
    if root.get("byte_order").unwrap_or("LittleEndian") != "LittleEndian" {
        return Err(Fail::Unsupported("big-endian XML".into()));
    }
    let header64 = match root.get("header_type").unwrap_or("UInt32") {
        "UInt64" => true,
        "UInt32" => false,
        h => return Err(bad(format!("unknown header_type {h}"))),
    };
    let compressed = match root.get("compressor") {
        None | Some("") => false,
        Some("vtkZLibDataCompressor") => true,
        Some(c) => return Err(Fail::Unsupported(format!("compressor {c}"))),
    };
    Ok((header64, compressed))
}

/// Where the appended data starts (raw bytes, or base64 text whose offsets count
/// characters) and whether it is base64; `None` without `<AppendedData>`.
fn appended_start(path: &Path, data: &[u8], app_tag: Option<usize>) -> Step<(Option<usize>, bool)> {
    let Some(a) = app_tag else {
        return Ok((None, false));
    };
    let rest = &data[a..];
    let Some(gt) = rest.iter().position(|&c| c == b'>') else {
        return Err(Error::format(path, "unterminated <AppendedData>").into());
    };
    let tag_text = String::from_utf8_lossy(&rest[..gt]);
    let b64 = tag_text.contains("base64");
    let Some(us) = rest[gt..].iter().position(|&c| c == b'_') else {
        return Err(Error::format(path, "appended data has no `_` marker").into());
    };
    Ok((Some(a + gt + us + 1), b64))
}

/// The piece's counts.
#[derive(Clone, Copy)]
struct Piece {
    points: usize,
    polys: usize,
}

/// Every `DataArray` / `Array` with the section it sits in, and the piece's counts (one
/// piece only; several go to vtkio).
fn collect_arrays(path: &Path, xml: &str, tags: &[Tag]) -> Step<(Vec<ArrayDesc>, Piece)> {
    let mut stack: Vec<String> = Vec::new();
    let mut arrays = Vec::new();
    let mut pieces = 0;
    let mut piece = Piece {
        points: 0,
        polys: 0,
    };
    for t in tags {
        if t.closing {
            stack.pop();
            continue;
        }
        if t.name == "Piece" {
            pieces += 1;
            let count = |k: &str| t.get(k).and_then(|v| v.parse().ok()).unwrap_or(0);
            piece = Piece {
                points: count("NumberOfPoints"),
                polys: count("NumberOfPolys"),
            };
        }
        if t.name == "DataArray" || t.name == "Array" {
            arrays.push(array_desc(path, xml, t, section_of(&stack))?);
        }
        if !t.self_closing {
            stack.push(t.name.clone());
        }
    }
    if pieces > 1 {
        return Err(Fail::Unsupported("several pieces".into()));
    }
    Ok((arrays, piece))
}

/// The innermost PolyData section on the tag stack.
fn section_of(stack: &[String]) -> Section {
    stack
        .iter()
        .rev()
        .find_map(|s| match s.as_str() {
            "Points" => Some(Section::Points),
            "Polys" => Some(Section::Polys),
            "PointData" => Some(Section::PointData),
            "CellData" => Some(Section::CellData),
            "FieldData" => Some(Section::FieldData),
            "Verts" | "Lines" | "Strips" => Some(Section::Other),
            _ => None,
        })
        .unwrap_or(Section::Other)
}

/// One array's description from its tag (and its inline text).
fn array_desc(path: &Path, xml: &str, t: &Tag, section: Section) -> Step<ArrayDesc> {
    let format = t.get("format").unwrap_or("ascii");
    let (offset, ascii) = match format {
        "appended" => {
            let Some(o) = t.get("offset").and_then(|v| v.parse().ok()) else {
                return Err(Error::format(
                    path,
                    format!("array {:?} has no valid offset", t.get("Name")),
                )
                .into());
            };
            (Some(o), String::new())
        }
        "ascii" | "binary" => {
            let end = xml[t.end..]
                .find('<')
                .map(|e| t.end + e)
                .unwrap_or(xml.len());
            (
                None,
                if t.self_closing {
                    String::new()
                } else {
                    xml[t.end..end].to_string()
                },
            )
        }
        f => return Err(Fail::Unsupported(format!("{f} arrays"))),
    };
    Ok(ArrayDesc {
        section,
        name: t.get("Name").unwrap_or("").to_string(),
        vtk_type: t.get("type").unwrap_or("").to_string(),
        ncomp: t
            .get("NumberOfComponents")
            .and_then(|v| v.parse().ok())
            .unwrap_or(1),
        offset,
        ascii,
        binary: format == "binary",
    })
}

/// What decoding an array needs to know of the file.
struct Decoder<'a> {
    path: &'a Path,
    data: &'a [u8],
    header64: bool,
    compressed: bool,
    app_start: Option<usize>,
    app_b64: bool,
    /// Every appended array's offset (a base64 array runs to the next one).
    offsets: Vec<usize>,
}

impl Decoder<'_> {
    /// The values of array `a`, wherever they are stored.
    fn decode(&self, a: &ArrayDesc) -> Result<Nums> {
        let path = self.path;
        match a.offset {
            None if a.binary => {
                let bytes = inline_binary_bytes(
                    path,
                    &a.name,
                    a.ascii.as_bytes(),
                    self.header64,
                    self.compressed,
                )?;
                decode_binary(path, &a.vtk_type, &bytes)
            }
            None => decode_ascii(path, a),
            Some(o) => {
                let Some(s) = self.app_start else {
                    return Err(Error::format(
                        path,
                        format!(
                            "array `{}` is appended but there is no AppendedData",
                            a.name
                        ),
                    ));
                };
                let bytes = if self.app_b64 {
                    self.appended_base64(a, s, o)?
                } else {
                    appended_bytes(path, self.data, s + o, self.header64, self.compressed)?
                };
                decode_binary(path, &a.vtk_type, &bytes)
            }
        }
    }

    /// A base64 appended array: its characters run to the next array's offset or to the
    /// end of the base64 run.
    fn appended_base64(&self, a: &ArrayDesc, s: usize, o: usize) -> Result<Vec<u8>> {
        let data = self.data;
        let start = s + o;
        let run_end = data
            .get(start..)
            .and_then(|r| {
                r.iter()
                    .position(|c| !(c.is_ascii_alphanumeric() || matches!(c, b'+' | b'/' | b'=')))
            })
            .map_or(data.len(), |e| start + e);
        let end = self
            .offsets
            .iter()
            .copied()
            .filter(|&b| b > o)
            .min()
            .map_or(run_end, |b| (s + b).min(run_end));
        let text = data.get(start..end.max(start)).ok_or_else(|| {
            Error::format(
                self.path,
                format!("array `{}`: offset {o} past the end", a.name),
            )
        })?;
        inline_binary_bytes(self.path, &a.name, text, self.header64, self.compressed)
    }
}

/// Points, polygons (fan-triangulated) and the `SPACE` field-data string.
fn read_geometry(dec: &Decoder, arrays: &[ArrayDesc], piece: Piece) -> Step<(Mesh, Option<Space>)> {
    let path = dec.path;
    let mut space = None;
    let mut mesh = Mesh::default();
    let mut conn = None;
    let mut offs = None;
    for a in arrays {
        match a.section {
            Section::FieldData if a.name == "SPACE" && a.vtk_type == "String" => {
                let codes: Vec<u8> = a
                    .ascii
                    .split_whitespace()
                    .filter_map(|w| w.parse().ok())
                    .collect();
                let s = String::from_utf8_lossy(&codes);
                space = if s.contains("RAS") {
                    Some(Space::Ras)
                } else if s.contains("LPS") {
                    Some(Space::Lps)
                } else {
                    None
                };
            }
            Section::Points => {
                let f = dec.decode(a)?.as_f32();
                if a.ncomp != 3 || f.len() != 3 * piece.points {
                    return Err(Error::format(
                        path,
                        format!(
                            "Points has {} values, expected 3 × {}",
                            f.len(),
                            piece.points
                        ),
                    )
                    .into());
                }
                mesh.positions = f
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect();
            }
            Section::Polys if a.name == "connectivity" => conn = Some(dec.decode(a)),
            Section::Polys if a.name == "offsets" => offs = Some(dec.decode(a)),
            _ => {}
        }
    }
    if piece.points > 0 && mesh.positions.is_empty() {
        return Err(Error::format(path, "no Points array").into());
    }
    match (conn, offs) {
        (Some(c), Some(o)) => {
            let (c, o) = (c?.as_i64(), o?.as_i64());
            if o.len() != piece.polys && o.len() != piece.polys + 1 {
                return Err(Error::format(
                    path,
                    format!("Polys has {} offsets, expected {}", o.len(), piece.polys),
                )
                .into());
            }
            mesh.triangles = polys_to_triangles(path, &c, &o, mesh.positions.len())?;
        }
        (None, None) if piece.polys == 0 => {}
        _ => return Err(Error::format(path, "Polys needs both connectivity and offsets").into()),
    }
    Ok((mesh, space))
}

/// Point data, and cell data when every polygon is a triangle (otherwise the cell
/// values no longer match the faces).
fn read_attributes(dec: &Decoder, arrays: &[ArrayDesc], piece: Piece, mesh: &mut Mesh) -> Step<()> {
    let all_tris = mesh.triangles.len() == piece.polys;
    for a in arrays {
        let (target, n) = match a.section {
            Section::PointData => (&mut mesh.point_data, piece.points),
            Section::CellData if all_tris => (&mut mesh.cell_data, piece.polys),
            _ => continue,
        };
        let nums = dec.decode(a)?;
        if let Some(attr) = to_attribute(&nums, a.ncomp, n) {
            target.push((a.name.clone(), attr));
        }
    }
    Ok(())
}

fn find_bytes(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

fn decode_ascii(path: &Path, a: &ArrayDesc) -> Result<Nums> {
    let bad = || Error::format(path, format!("array `{}`: bad ascii value", a.name));
    if a.vtk_type.starts_with("Float") {
        a.ascii
            .split_whitespace()
            .map(|w| w.parse::<f64>().map_err(|_| bad()))
            .collect::<Result<_>>()
            .map(Nums::F)
    } else {
        a.ascii
            .split_whitespace()
            .map(|w| w.parse::<i64>().map_err(|_| bad()))
            .collect::<Result<_>>()
            .map(Nums::I)
    }
}

/// Decodes an inline `format="binary"` array: base64 of the same header + payload as
/// appended data. VTK encodes the header and the payload as two base64 strings (each
/// padded); a single joint string is accepted too.
fn inline_binary_bytes(
    path: &Path,
    name: &str,
    text: &[u8],
    header64: bool,
    compressed: bool,
) -> Result<Vec<u8>> {
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD;
    let text: Vec<u8> = text
        .iter()
        .copied()
        .filter(|c| !c.is_ascii_whitespace())
        .collect();
    let bad = |m: String| Error::format(path, format!("array `{name}`: {m}"));
    let hs = if header64 { 8 } else { 4 };
    // The first word decodes the same way whether or not the header is encoded apart.
    let first = text
        .get(..12)
        .ok_or_else(|| bad("base64 data too short".into()))?;
    let first = b64
        .decode(first)
        .map_err(|e| bad(format!("bad base64: {e}")))?;
    let word0 = if header64 {
        u64::from_le_bytes(first[..8].try_into().expect("9 bytes")) as usize
    } else {
        u32::from_le_bytes(first[..4].try_into().expect("9 bytes")) as usize
    };
    let header_len = if compressed {
        // Block count, bounded by what the text could hold.
        if word0 > text.len() {
            return Err(bad(format!("header claims {word0} blocks")));
        }
        hs * (3 + word0)
    } else {
        hs
    };
    let hc = header_len.div_ceil(3) * 4;
    // Separate encodings: header chars then payload chars; else one joint string.
    if let (Some(h), Some(d)) = (text.get(..hc), text.get(hc..)) {
        if let (Ok(mut h), Ok(d)) = (b64.decode(h), b64.decode(d)) {
            if h.len() == header_len {
                h.extend_from_slice(&d);
                if let Ok(out) = appended_bytes(path, &h, 0, header64, compressed) {
                    return Ok(out);
                }
            }
        }
    }
    let raw = b64
        .decode(&text)
        .map_err(|e| bad(format!("bad base64: {e}")))?;
    appended_bytes(path, &raw, 0, header64, compressed)
}

/// Reads one appended array's payload (decompressed) starting at byte `at`.
fn appended_bytes(
    path: &Path,
    data: &[u8],
    at: usize,
    header64: bool,
    compressed: bool,
) -> Result<Vec<u8>> {
    let hs = if header64 { 8 } else { 4 };
    let trunc = || Error::format(path, format!("appended data truncated at byte {at}"));
    let word = |i: usize| -> Result<usize> {
        let s = at.checked_add(i * hs).ok_or_else(trunc)?;
        let b = data.get(s..s + hs).ok_or_else(trunc)?;
        Ok(if header64 {
            u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize
        } else {
            u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize
        })
    };
    if !compressed {
        let n = word(0)?;
        let s = at + hs;
        return data
            .get(s..s.checked_add(n).ok_or_else(trunc)?)
            .map(<[u8]>::to_vec)
            .ok_or_else(trunc);
    }
    let nb = word(0)?;
    let bs = word(1)?;
    let last = word(2)?;
    if nb > data.len() / hs {
        return Err(trunc());
    }
    let sizes: Vec<usize> = (0..nb).map(|i| word(3 + i)).collect::<Result<_>>()?;
    let mut p = at + hs * (3 + nb);
    let total = if nb == 0 {
        0
    } else {
        bs * (nb - 1) + if last == 0 { bs } else { last }
    };
    let mut out = Vec::with_capacity(total.min(1 << 31));
    for (i, &cs) in sizes.iter().enumerate() {
        let block = data
            .get(p..p.checked_add(cs).ok_or_else(trunc)?)
            .ok_or_else(trunc)?;
        let expect = if i + 1 == nb && last != 0 { last } else { bs };
        let before = out.len();
        let mut d = flate2::read::ZlibDecoder::new(block);
        std::io::Read::read_to_end(&mut d, &mut out)
            .map_err(|e| Error::format(path, format!("zlib block {i} at byte {p}: {e}")))?;
        if out.len() - before != expect {
            return Err(Error::format(
                path,
                format!(
                    "zlib block {i} gave {} bytes, expected {expect}",
                    out.len() - before
                ),
            ));
        }
        p += cs;
    }
    Ok(out)
}

#[allow(clippy::modulo_one, clippy::unnecessary_cast)]
fn decode_binary(path: &Path, ty: &str, b: &[u8]) -> Result<Nums> {
    macro_rules! conv {
        ($t:ty, $n:expr, $variant:ident, $cast:ty) => {{
            if b.len() % $n != 0 {
                return Err(Error::format(
                    path,
                    format!("{ty} array of {} bytes", b.len()),
                ));
            }
            Nums::$variant(
                b.chunks_exact($n)
                    .map(|c| <$t>::from_le_bytes(c.try_into().expect("size")) as $cast)
                    .collect(),
            )
        }};
    }
    Ok(match ty {
        "Float32" => conv!(f32, 4, F, f64),
        "Float64" => conv!(f64, 8, F, f64),
        "Int8" => conv!(i8, 1, I, i64),
        "UInt8" => conv!(u8, 1, I, i64),
        "Int16" => conv!(i16, 2, I, i64),
        "UInt16" => conv!(u16, 2, I, i64),
        "Int32" => conv!(i32, 4, I, i64),
        "UInt32" => conv!(u32, 4, I, i64),
        "Int64" => conv!(i64, 8, I, i64),
        "UInt64" => conv!(u64, 8, I, i64),
        t => return Err(Error::format(path, format!("unsupported array type {t}"))),
    })
}
