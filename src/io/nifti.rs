//! NIfTI-1 / NIfTI-2 reader and writer (`.nii`, `.nii.gz`).
//!
//! # Format
//!
//! A single-file NIfTI image is a fixed-size binary header followed (at byte `vox_offset`)
//! by the raw voxel samples in Fortran order (`i` fastest), the same order as
//! [`Volume`]'s memory layout, so the data is decoded without reshuffling.
//!
//! - **NIfTI-1**: 348-byte header, magic `"n+1\0"`, 32-bit fields (dims are `i16`, floats
//!   are `f32`).
//! - **NIfTI-2**: 540-byte header, magic `"n+2\0\r\n\x1a\n"`, 64-bit fields.
//! - The byte order is detected from `sizeof_hdr` (348 or 540 read in either order), the
//!   version from the same field, and gzip compression from the file's first two bytes
//!   (`1f 8b`), not from its extension. Concatenated gzip members are accepted.
//! - Header/image pairs (`.hdr`/`.img`, magic `ni1`/`ni2`) are refused.
//!
//! # Geometry
//!
//! NIfTI maps the centre of voxel `(i, j, k)` to a **RAS** world point (+x right,
//! +y anterior, +z superior, mm). The affine is chosen as the standard prescribes:
//!
//! 1. `sform_code > 0`: the rows `srow_x`, `srow_y`, `srow_z`. The 3×3 part may be sheared;
//!    spacing is taken as its column norms and the direction as its normalized columns.
//! 2. else `qform_code > 0`: the unit quaternion `(a, b, c, d)` with
//!    `a = sqrt(1 - b² - c² - d²)` (0 when `a² < 1e-7`, as nifti1_io does), scaled by `pixdim[1..=3]` with `qfac = pixdim[0]`
//!    (0 is read as 1) applied to the k axis, translated by `qoffset_{x,y,z}`.
//! 3. else ("method 1"): `diag(pixdim[1], pixdim[2], pixdim[3])`, origin 0. This is mapped
//!    through the same RAS→LPS rule as the other two, as ITK does (nibabel instead flips
//!    x and centres the image, so readers disagree on such files).
//!
//! medsurf's world frame is **LPS** (see [`crate::volume`]), so the first two rows of the
//! 4×4 RAS affine (x and y) are negated on load and again on write.
//!
//! Refused (with an [`Error`] naming the file and the header field): non-finite affine
//! entries, zero/negative/non-finite `pixdim[1..=3]` where they are used, a singular affine,
//! and anything [`Grid::validate`] rejects (reported as [`Error::Grid`]).
//!
//! # Data contract
//!
//! - `dim[0]` is 1..=7 and every dimension beyond the third must be 1 (a 3-D image stored as
//!   a 4-D/5-D one with one volume is fine; a time series is refused naming `dim[4]`).
//!   Missing trailing dims (a 1-D or 2-D image) are read as 1.
//! - Datatypes: `uint8`, `int8`, `int16`, `uint16`, `int32`, `uint32`, `int64`, `uint64`,
//!   `float32`, `float64`. Complex, RGB and `float128` are refused naming `datatype`.
//!   `bitpix` is not trusted (the datatype decides the sample size).
//! - Nothing is allocated from header sizes before they are plausible: the voxel count is
//!   capped at [`MAX_VOXELS`]; for `.nii` the file must hold `vox_offset` + the data; for
//!   `.nii.gz` the data must fit the maximal deflate ratio of the compressed size, and the
//!   buffer grows as the stream actually delivers bytes (an early end is an error).
//! - `scl_slope`/`scl_inter`: a slope of 0 or a non-finite slope means "no scaling"
//!   (slope 1, inter 0); a non-finite inter with a valid slope is read as 0.
//! - Result: data whose scaled values are all whole numbers in `0..=65535` becomes
//!   [`Image::Labels`] (`u16`), whatever the datatype (a segmentation saved as float32
//!   is still a label map); everything else (negative, fractional, NaN) becomes
//!   [`Image::Scalar`] (`f32`, computed as `slope * v + inter` in `f64`). NaN samples
//!   in float data stay NaN.
//!
//! # Writer
//!
//! [`write_labels`] / [`write_scalar`] write a single-file NIfTI-1 header (`vox_offset`
//! 352, no extensions, units mm) with `sform_code = 1` and, when the direction is
//! orthonormal, `qform_code = 1` (quaternion of the rotation, `qfac = pixdim[0]` from the
//! sign of the determinant). A sheared direction gets `qform_code = 0` (sform only).
//! Paths ending in `.gz` are gzip-compressed. Output goes through
//! [`write_atomic`], so a failure leaves no partial file. NIfTI-1 stores the affine as
//! `f32`: geometry survives a round trip to about 1e-7 relative precision.
use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::Image;
use crate::volume::{Grid, GridError, LabelMap, Volume};
use glam::{DMat3, DQuat, DVec3};
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

/// What the header said, for `medsurf info` and reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NiftiInfo {
    /// 1 or 2.
    pub version: u8,
    /// Datatype name (e.g. "uint8", "int16", "float32").
    pub datatype: String,
    /// sform_code.
    pub sform_code: i32,
    /// qform_code.
    pub qform_code: i32,
    /// Which affine was used: "sform", "qform" or "pixdim".
    pub affine_source: String,
    /// scl_slope as applied (1 when the header said 0).
    pub scl_slope: f64,
    /// scl_inter as applied.
    pub scl_inter: f64,
    /// descrip field.
    pub descrip: String,
}

/// Largest voxel count the reader accepts (2³², e.g. 1625³). Larger headers are refused
/// naming `dim` before anything is allocated.
pub const MAX_VOXELS: u64 = 1 << 32;

/// gzip compression level used by the writers (1–9). Measured on a 512³ label map: level 2
/// is as fast as level 1 (~90 ms) and 3.5× smaller; the default 6 is 2× slower for 30% less.
pub const GZIP_LEVEL: u32 = 2;

/// Upper bound on deflate's compression ratio (the format's maximum is about 1032:1).
const MAX_DEFLATE_RATIO: u64 = 1100;

/// First allocation for decompressed data; the buffer then doubles as data arrives.
const INITIAL_GZ_BUFFER: usize = 64 << 20;

/// Tolerance on `DᵀD - I` below which the written direction counts as a rotation.
const ORTHONORMAL_TOL: f64 = 1e-5;

const NIFTI1_SIZE: usize = 348;
const NIFTI2_SIZE: usize = 540;
const NIFTI1_MAGIC: &[u8; 4] = b"n+1\0";
const NIFTI2_MAGIC: &[u8; 8] = b"n+2\0\r\n\x1a\n";

/// Reads a NIfTI file. Integer data that is a valid u16 label map after scaling comes back
/// as [`Image::Labels`], everything else as [`Image::Scalar`] (`f32`). World frame LPS mm.
/// See the module docs for the accepted headers and the geometry rules.
pub fn read(path: &Path) -> Result<(Image, NiftiInfo)> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    read_from(path, file_len, BufReader::with_capacity(1 << 20, file))
}

/// Reads a NIfTI image held in memory: the bytes of a `.nii` or `.nii.gz` file (gzip is
/// detected by its magic). `name` only labels the error messages. Same rules and checks
/// as [`read`], which goes through the same code (the fuzz target `nifti_load` uses this).
pub fn read_bytes(name: &Path, bytes: &[u8]) -> Result<(Image, NiftiInfo)> {
    read_from(name, bytes.len() as u64, bytes)
}

/// [`read`] on any buffered stream of `file_len` bytes.
fn read_from<R: BufRead>(path: &Path, file_len: u64, mut br: R) -> Result<(Image, NiftiInfo)> {
    let head = br.fill_buf().map_err(|e| Error::io(path, e))?;
    let gz = head.len() >= 2 && head[0] == 0x1f && head[1] == 0x8b;
    let src = Source { path, file_len, gz };
    if gz {
        load(&src, &mut flate2::bufread::MultiGzDecoder::new(br))
    } else {
        load(&src, &mut br)
    }
}

/// An image from samples held in memory in Fortran order (`i` fastest), by the rule the
/// reader applies to a file's data: whole numbers in `0..=65535` make [`Image::Labels`],
/// anything else [`Image::Scalar`]. `datatype` is a NIfTI datatype name (`uint8`, `int8`,
/// `int16`, `uint16`, `int32`, `uint32`, `int64`, `uint64`, `float32`, `float64`); `raw`
/// holds `grid.len()` samples of it in the given byte order. The Python package hands
/// numpy arrays over through this, so an array and the NIfTI file of the same samples
/// give the same image. Errors name `what` (e.g. "volume") and the field.
pub fn image_from_samples(
    what: &str,
    raw: &[u8],
    datatype: &str,
    big_endian: bool,
    grid: Grid,
) -> Result<Image> {
    const TYPES: [DataType; 10] = [
        DataType::U8,
        DataType::I8,
        DataType::I16,
        DataType::U16,
        DataType::I32,
        DataType::U32,
        DataType::I64,
        DataType::U64,
        DataType::F32,
        DataType::F64,
    ];
    let dt = TYPES
        .into_iter()
        .find(|t| t.name() == datatype)
        .ok_or_else(|| {
            let names: Vec<&str> = TYPES.iter().map(|t| t.name()).collect();
            Error::Usage(format!(
                "{what}: dtype {datatype} is not supported; expected one of {} (or bool)",
                names.join(", ")
            ))
        })?;
    grid.validate()
        .map_err(|e| Error::Usage(format!("{what}: {e}")))?;
    let want = (grid.len() as u64).saturating_mul(dt.size() as u64);
    if raw.len() as u64 != want {
        return Err(Error::Usage(format!(
            "{what}: {} bytes of {datatype} samples for a {} × {} × {} grid; expected {want}",
            raw.len(),
            grid.dims[0],
            grid.dims[1],
            grid.dims[2]
        )));
    }
    Ok(convert(raw, dt, big_endian, 1.0, 0.0, grid))
}

/// Writes a label volume (uint8 if all labels < 256, else uint16) with sform and qform
/// (code 1, scanner), converting LPS → RAS. `.nii.gz` is gzip-compressed. Atomic.
pub fn write_labels(path: &Path, vol: &Volume<u16>) -> Result<()> {
    let data = vol.as_fortran_slice();
    let max = data.iter().copied().max().unwrap_or(0);
    if max < 256 {
        write_impl(path, &vol.grid, DataType::U8, |w| {
            write_chunked(w, data, |buf, v| buf.push(v as u8))
        })
    } else {
        write_impl(path, &vol.grid, DataType::U16, |w| {
            write_chunked(w, data, |buf, v| buf.extend_from_slice(&v.to_le_bytes()))
        })
    }
}

/// Writes a float32 volume, as [`write_labels`] does for labels.
pub fn write_scalar(path: &Path, vol: &Volume<f32>) -> Result<()> {
    let data = vol.as_fortran_slice();
    write_impl(path, &vol.grid, DataType::F32, |w| {
        write_chunked(w, data, |buf, v| buf.extend_from_slice(&v.to_le_bytes()))
    })
}

// ---------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------

/// The file being read.
struct Source<'a> {
    path: &'a Path,
    file_len: u64,
    gz: bool,
}

impl Source<'_> {
    /// Maps a read error: decompression errors are format errors, the rest OS errors.
    fn read_err(&self, e: std::io::Error, what: &str) -> Error {
        if self.gz {
            Error::format(
                self.path,
                format!("corrupt or truncated gzip stream while reading the {what}: {e}"),
            )
        } else {
            Error::io(self.path, e)
        }
    }
}

/// Supported sample types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DataType {
    U8,
    I8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl DataType {
    fn from_code(code: i32) -> std::result::Result<Self, &'static str> {
        Ok(match code {
            2 => DataType::U8,
            256 => DataType::I8,
            4 => DataType::I16,
            512 => DataType::U16,
            8 => DataType::I32,
            768 => DataType::U32,
            1024 => DataType::I64,
            1280 => DataType::U64,
            16 => DataType::F32,
            64 => DataType::F64,
            1 => return Err("binary (1-bit)"),
            32 => return Err("complex64"),
            128 => return Err("RGB24"),
            1536 => return Err("float128"),
            1792 => return Err("complex128"),
            2048 => return Err("complex256"),
            2304 => return Err("RGBA32"),
            _ => return Err("unknown"),
        })
    }

    fn code(self) -> i16 {
        match self {
            DataType::U8 => 2,
            DataType::I8 => 256,
            DataType::I16 => 4,
            DataType::U16 => 512,
            DataType::I32 => 8,
            DataType::U32 => 768,
            DataType::I64 => 1024,
            DataType::U64 => 1280,
            DataType::F32 => 16,
            DataType::F64 => 64,
        }
    }

    fn size(self) -> usize {
        match self {
            DataType::U8 | DataType::I8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::I32 | DataType::U32 | DataType::F32 => 4,
            DataType::I64 | DataType::U64 | DataType::F64 => 8,
        }
    }

    fn name(self) -> &'static str {
        match self {
            DataType::U8 => "uint8",
            DataType::I8 => "int8",
            DataType::I16 => "int16",
            DataType::U16 => "uint16",
            DataType::I32 => "int32",
            DataType::U32 => "uint32",
            DataType::I64 => "int64",
            DataType::U64 => "uint64",
            DataType::F32 => "float32",
            DataType::F64 => "float64",
        }
    }
}

/// The header fields medsurf uses, version-independent, already range-checked.
struct Header {
    version: u8,
    big_endian: bool,
    dims: [usize; 3],
    datatype: DataType,
    pixdim: [f64; 8],
    vox_offset: u64,
    scl_slope: f64,
    scl_inter: f64,
    qform_code: i32,
    sform_code: i32,
    quatern: [f64; 3],
    qoffset: [f64; 3],
    srow: [[f64; 4]; 3],
    descrip: String,
}

impl Header {
    fn voxels(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }
}

/// Fixed-offset field access with a given byte order.
struct Fields<'a> {
    b: &'a [u8],
    big: bool,
}

impl Fields<'_> {
    fn arr<const N: usize>(&self, off: usize) -> [u8; N] {
        self.b[off..off + N]
            .try_into()
            .expect("offset inside the header")
    }
    fn i16(&self, off: usize) -> i16 {
        let a = self.arr(off);
        if self.big {
            i16::from_be_bytes(a)
        } else {
            i16::from_le_bytes(a)
        }
    }
    fn i32(&self, off: usize) -> i32 {
        let a = self.arr(off);
        if self.big {
            i32::from_be_bytes(a)
        } else {
            i32::from_le_bytes(a)
        }
    }
    fn i64(&self, off: usize) -> i64 {
        let a = self.arr(off);
        if self.big {
            i64::from_be_bytes(a)
        } else {
            i64::from_le_bytes(a)
        }
    }
    fn f32(&self, off: usize) -> f64 {
        let a = self.arr(off);
        (if self.big {
            f32::from_be_bytes(a)
        } else {
            f32::from_le_bytes(a)
        }) as f64
    }
    fn f64(&self, off: usize) -> f64 {
        let a = self.arr(off);
        if self.big {
            f64::from_be_bytes(a)
        } else {
            f64::from_le_bytes(a)
        }
    }
    fn text(&self, off: usize, len: usize) -> String {
        let s = &self.b[off..off + len];
        let end = s.iter().position(|&c| c == 0).unwrap_or(len);
        String::from_utf8_lossy(&s[..end]).trim_end().to_string()
    }
}

/// Reads until `buf` is full or the stream ends; returns the number of bytes read.
fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// What [`probe`] reads from a header alone: enough to size the load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NiftiProbe {
    /// Voxels per axis (validated: product ≤ [`MAX_VOXELS`]).
    pub dims: [usize; 3],
    /// Bytes per stored sample.
    pub sample_bytes: usize,
}

/// Reads and validates only the header (and the geometry it describes), not the data: a
/// cheap size probe, e.g. for planning memory in `batch`. Errors as [`read`] would give
/// them for the header; the data size is checked against the file by [`read`] only.
pub fn probe(path: &Path) -> Result<NiftiProbe> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut br = BufReader::with_capacity(1 << 16, file);
    let head = br.fill_buf().map_err(|e| Error::io(path, e))?;
    let gz = head.len() >= 2 && head[0] == 0x1f && head[1] == 0x8b;
    let src = Source { path, file_len, gz };
    let (h, _, _) = if gz {
        read_header(&src, &mut flate2::bufread::MultiGzDecoder::new(br))?
    } else {
        read_header(&src, &mut br)?
    };
    Ok(NiftiProbe {
        dims: h.dims,
        sample_bytes: h.datatype.size(),
    })
}

/// Reads, parses and validates the header; returns it, its grid and its size in bytes.
fn read_header<R: Read>(src: &Source, r: &mut R) -> Result<(Header, Grid, usize)> {
    let path = src.path;
    let mut raw = [0u8; NIFTI2_SIZE];
    let got = read_full(r, &mut raw[..NIFTI1_SIZE]).map_err(|e| src.read_err(e, "header"))?;
    if got < 4 {
        return Err(Error::format(
            path,
            format!("truncated: {got} bytes is too short for a NIfTI header"),
        ));
    }
    let (version, big_endian) = sniff_version(path, &raw)?;
    let size = if version == 1 {
        NIFTI1_SIZE
    } else {
        NIFTI2_SIZE
    };
    let got = if version == 2 && got == NIFTI1_SIZE {
        got + read_full(r, &mut raw[NIFTI1_SIZE..]).map_err(|e| src.read_err(e, "header"))?
    } else {
        got
    };
    if got < size {
        return Err(Error::format(
            path,
            format!("truncated: the NIfTI-{version} header needs {size} bytes, the file holds only {got}"),
        ));
    }
    check_magic(path, &raw, version)?;
    let h = parse_header(path, &raw[..size], version, big_endian)?;
    let grid = geometry(path, &h)?;
    Ok((h, grid, size))
}

fn load<R: Read>(src: &Source, r: &mut R) -> Result<(Image, NiftiInfo)> {
    let path = src.path;
    let (h, grid, size) = read_header(src, r)?;

    // Plausibility of the data size before anything is allocated.
    let nbytes = (h.voxels() as u64) * h.datatype.size() as u64; // both capped: no overflow
    let end = h.vox_offset.checked_add(nbytes).ok_or_else(|| {
        Error::header(
            path,
            "vox_offset",
            format!("{} is absurdly large", h.vox_offset),
        )
    })?;
    let describe = || {
        format!(
            "{} × {} × {} {} voxels = {nbytes} bytes at offset {}",
            h.dims[0],
            h.dims[1],
            h.dims[2],
            h.datatype.name(),
            h.vox_offset
        )
    };
    if src.gz {
        let cap = src
            .file_len
            .saturating_mul(MAX_DEFLATE_RATIO)
            .saturating_add(1 << 20);
        if h.vox_offset > cap {
            return Err(Error::header(
                path,
                "vox_offset",
                format!(
                    "{} is past the end of what a {}-byte gzip file can hold",
                    h.vox_offset, src.file_len
                ),
            ));
        }
        if end > cap {
            return Err(Error::header(
                path,
                "dim",
                format!(
                    "the header describes {}, more than a {}-byte gzip file can hold",
                    describe(),
                    src.file_len
                ),
            ));
        }
    } else {
        if h.vox_offset > src.file_len {
            return Err(Error::header(
                path,
                "vox_offset",
                format!(
                    "{} is past the end of the {}-byte file",
                    h.vox_offset, src.file_len
                ),
            ));
        }
        if end > src.file_len {
            return Err(Error::format(
                path,
                format!(
                    "truncated: the header describes {}, but the file ends {} bytes short ({} bytes)",
                    describe(),
                    end - src.file_len,
                    src.file_len
                ),
            ));
        }
    }

    // Skip extensions up to vox_offset.
    let skip = h.vox_offset - size as u64;
    let skipped = std::io::copy(&mut r.by_ref().take(skip), &mut std::io::sink())
        .map_err(|e| src.read_err(e, "header extensions"))?;
    if skipped < skip {
        return Err(Error::header(
            path,
            "vox_offset",
            format!(
                "{} is past the end of the data ({} bytes)",
                h.vox_offset,
                size as u64 + skipped
            ),
        ));
    }

    let nbytes = nbytes as usize;
    let data = if src.gz {
        let mut data: Vec<u8> = Vec::new();
        let mut filled = 0usize;
        while filled < nbytes {
            if filled == data.len() {
                let new_len = nbytes.min((data.len() * 2).max(INITIAL_GZ_BUFFER));
                data.resize(new_len, 0);
            }
            match r.read(&mut data[filled..]) {
                Ok(0) => break,
                Ok(k) => filled += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(src.read_err(e, "voxel data")),
            }
        }
        if filled < nbytes {
            return Err(Error::format(
                path,
                format!(
                    "truncated: the gzip stream ends after {filled} of the {nbytes} data bytes the header describes ({})",
                    describe()
                ),
            ));
        }
        // Drain the rest so the gzip trailer (CRC, length) is verified.
        std::io::copy(r, &mut std::io::sink()).map_err(|e| src.read_err(e, "end of the stream"))?;
        data
    } else {
        let mut data = vec![0u8; nbytes];
        r.read_exact(&mut data).map_err(|e| Error::io(path, e))?;
        data
    };

    let (slope, inter) = scaling(h.scl_slope, h.scl_inter);
    let image = convert(&data, h.datatype, h.big_endian, slope, inter, grid);
    let info = NiftiInfo {
        version: h.version,
        datatype: h.datatype.name().to_string(),
        sform_code: h.sform_code,
        qform_code: h.qform_code,
        affine_source: affine_source(&h).to_string(),
        scl_slope: slope,
        scl_inter: inter,
        descrip: h.descrip.clone(),
    };
    Ok((image, info))
}

/// Version and byte order from `sizeof_hdr`.
fn sniff_version(path: &Path, raw: &[u8]) -> Result<(u8, bool)> {
    let le = i32::from_le_bytes(raw[0..4].try_into().expect("4 bytes"));
    let be = i32::from_be_bytes(raw[0..4].try_into().expect("4 bytes"));
    let (version, big) = match (le, be) {
        (348, _) => (1, false),
        (540, _) => (2, false),
        (_, 348) => (1, true),
        (_, 540) => (2, true),
        _ => {
            return Err(Error::header(
                path,
                "sizeof_hdr",
                format!("{le} (byte-swapped {be}); expected 348 (NIfTI-1) or 540 (NIfTI-2) — not a NIfTI file?"),
            ))
        }
    };
    Ok((version, big))
}

/// The magic string must mark a single-file NIfTI of the version `sizeof_hdr` announced.
fn check_magic(path: &Path, raw: &[u8], version: u8) -> Result<()> {
    let (magic, expected, pair): (&[u8], &[u8], &[u8]) = if version == 1 {
        (&raw[344..348], NIFTI1_MAGIC, b"ni1\0")
    } else {
        (&raw[4..12], NIFTI2_MAGIC, b"ni2\0")
    };
    if magic != expected {
        let msg = if magic.starts_with(pair) {
            format!(
                "{:?} marks a header/image pair (.hdr + .img), which is not supported; expected a single file ({:?})",
                String::from_utf8_lossy(pair),
                String::from_utf8_lossy(expected)
            )
        } else {
            format!(
                "{:?}; expected {:?} for a single-file NIfTI-{version}",
                String::from_utf8_lossy(magic),
                String::from_utf8_lossy(expected)
            )
        };
        return Err(Error::header(path, "magic", msg));
    }
    Ok(())
}

fn parse_header(path: &Path, raw: &[u8], version: u8, big_endian: bool) -> Result<Header> {
    let f = Fields {
        b: raw,
        big: big_endian,
    };
    let v1 = version == 1;
    let size = raw.len();

    let mut dim = [0i64; 8];
    for (i, d) in dim.iter_mut().enumerate() {
        *d = if v1 {
            f.i16(40 + 2 * i) as i64
        } else {
            f.i64(16 + 8 * i)
        };
    }
    let ndim = dim[0];
    if !(1..=7).contains(&ndim) {
        return Err(Error::header(
            path,
            "dim[0]",
            format!("{ndim}; expected the number of dimensions, 1..=7 (3 for a volume)"),
        ));
    }
    let ndim = ndim as usize;
    for (i, &d) in dim.iter().enumerate().take(ndim + 1).skip(1) {
        if d < 1 {
            return Err(Error::header(
                path,
                format!("dim[{i}]"),
                format!("{d}; expected a size ≥ 1"),
            ));
        }
    }
    for (i, &d) in dim.iter().enumerate().take(ndim + 1).skip(4) {
        if d != 1 {
            return Err(Error::header(
                path,
                format!("dim[{i}]"),
                format!("{d}: this is a {ndim}-D image with more than one volume; expected 1 (medsurf reads single 3-D volumes)"),
            ));
        }
    }
    let d3 = |a: usize| if a <= ndim { dim[a] as u64 } else { 1 };
    let (nx, ny, nz) = (d3(1), d3(2), d3(3));
    let voxels = nx.checked_mul(ny).and_then(|v| v.checked_mul(nz));
    match voxels {
        Some(v) if v <= MAX_VOXELS => {}
        _ => {
            return Err(Error::header(
                path,
                "dim",
                format!(
                    "{nx} × {ny} × {nz} = {} voxels; expected at most {MAX_VOXELS}",
                    (nx as f64) * (ny as f64) * (nz as f64)
                ),
            ))
        }
    }

    let code = if v1 {
        f.i16(70) as i32
    } else {
        f.i16(12) as i32
    };
    let datatype = DataType::from_code(code).map_err(|name| {
        Error::header(
            path,
            "datatype",
            format!(
                "{code} ({name}) is not supported; expected uint8, int8, int16, uint16, int32, uint32, int64, uint64, float32 or float64"
            ),
        )
    })?;

    let mut pixdim = [0f64; 8];
    for (i, p) in pixdim.iter_mut().enumerate() {
        *p = if v1 {
            f.f32(76 + 4 * i)
        } else {
            f.f64(104 + 8 * i)
        };
    }

    let vox_offset = if v1 {
        let v = f.f32(108);
        if !v.is_finite() || v.fract() != 0.0 {
            return Err(Error::header(
                path,
                "vox_offset",
                format!("{v}; expected a whole number of bytes ≥ {size}"),
            ));
        }
        v
    } else {
        f.i64(168) as f64
    };
    if vox_offset < size as f64 {
        return Err(Error::header(
            path,
            "vox_offset",
            format!("{vox_offset} is before the end of the {size}-byte header"),
        ));
    }
    let vox_offset = vox_offset as u64;

    let (scl_slope, scl_inter) = if v1 {
        (f.f32(112), f.f32(116))
    } else {
        (f.f64(176), f.f64(184))
    };
    let (qform_code, sform_code) = if v1 {
        (f.i16(252) as i32, f.i16(254) as i32)
    } else {
        (f.i32(344), f.i32(348))
    };
    let g = |v1_off: usize, v2_off: usize| if v1 { f.f32(v1_off) } else { f.f64(v2_off) };
    let quatern = [g(256, 352), g(260, 360), g(264, 368)];
    let qoffset = [g(268, 376), g(272, 384), g(276, 392)];
    let mut srow = [[0f64; 4]; 3];
    for (r, row) in srow.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = g(280 + 16 * r + 4 * c, 400 + 32 * r + 8 * c);
        }
    }
    let descrip = if v1 { f.text(148, 80) } else { f.text(240, 80) };

    Ok(Header {
        version,
        big_endian,
        dims: [nx as usize, ny as usize, nz as usize],
        datatype,
        pixdim,
        vox_offset,
        scl_slope,
        scl_inter,
        qform_code,
        sform_code,
        quatern,
        qoffset,
        srow,
        descrip,
    })
}

fn affine_source(h: &Header) -> &'static str {
    if h.sform_code > 0 {
        "sform"
    } else if h.qform_code > 0 {
        "qform"
    } else {
        "pixdim"
    }
}

/// A `pixdim[i]` used as a voxel size: finite and > 0.
fn voxel_size(path: &Path, h: &Header, i: usize) -> Result<f64> {
    let v = h.pixdim[i];
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::header(
            path,
            format!("pixdim[{i}]"),
            format!("{v} is not a valid voxel size; expected a finite value > 0 mm"),
        ))
    }
}

fn finite(path: &Path, field: &str, vals: &[f64]) -> Result<()> {
    match vals.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::header(
            path,
            field,
            format!(
                "entry {i} is {}; expected finite numbers (values {vals:?})",
                vals[i]
            ),
        )),
    }
}

/// The index→RAS linear part and offset chosen by the sform/qform/pixdim rules, then
/// converted to an LPS [`Grid`].
fn geometry(path: &Path, h: &Header) -> Result<Grid> {
    let (m, t) = match affine_source(h) {
        "sform" => {
            for (r, name) in ["srow_x", "srow_y", "srow_z"].iter().enumerate() {
                finite(path, name, &h.srow[r])?;
            }
            let s = &h.srow;
            let col = |c: usize| DVec3::new(s[0][c], s[1][c], s[2][c]);
            (DMat3::from_cols(col(0), col(1), col(2)), col(3))
        }
        "qform" => {
            finite(path, "quatern_b/quatern_c/quatern_d", &h.quatern)?;
            finite(path, "qoffset_x/qoffset_y/qoffset_z", &h.qoffset)?;
            let [b, c, d] = h.quatern;
            let bcd = b * b + c * c + d * d;
            if bcd > 1.0 + 1e-5 {
                return Err(Error::header(
                    path,
                    "quatern_b/quatern_c/quatern_d",
                    format!(
                        "b² + c² + d² = {bcd} > 1; expected the vector part of a unit quaternion"
                    ),
                ));
            }
            // As the reference nifti1_io: when a² is within f32 rounding of 0, the rotation
            // is a half turn (a = 0) and (b, c, d) is renormalized; a = sqrt(a²) there would
            // amplify the rounding of b, c, d into a visible tilt.
            let a2 = 1.0 - bcd;
            let a = if a2 < 1e-7 { 0.0 } else { a2.sqrt() };
            let q = DQuat::from_xyzw(b, c, d, a).normalize();
            let qfac = h.pixdim[0];
            if !qfac.is_finite() {
                return Err(Error::header(
                    path,
                    "pixdim[0]",
                    format!("{qfac}; expected qfac = 1 or -1"),
                ));
            }
            let qfac = if qfac < 0.0 { -1.0 } else { 1.0 };
            let (dx, dy, dz) = (
                voxel_size(path, h, 1)?,
                voxel_size(path, h, 2)?,
                voxel_size(path, h, 3)?,
            );
            let r = DMat3::from_quat(q);
            let m = r * DMat3::from_diagonal(DVec3::new(dx, dy, qfac * dz));
            (m, DVec3::from_array(h.qoffset))
        }
        _ => {
            let (dx, dy, dz) = (
                voxel_size(path, h, 1)?,
                voxel_size(path, h, 2)?,
                voxel_size(path, h, 3)?,
            );
            (DMat3::from_diagonal(DVec3::new(dx, dy, dz)), DVec3::ZERO)
        }
    };
    // RAS → LPS: negate x and y rows.
    let flip = DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0));
    let l = flip * m;
    let origin = flip * t;
    Grid::from_linear(h.dims, l, origin).map_err(|source| match source {
        GridError::SingularAffine(msg) => {
            let field = if h.sform_code > 0 {
                "srow_x/srow_y/srow_z"
            } else {
                "quatern_b/quatern_c/quatern_d"
            };
            Error::header(
                path,
                field,
                format!("the affine is singular ({msg}); expected an invertible matrix"),
            )
        }
        source => Error::Grid {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// Slope and inter as applied: slope 0 or non-finite means no scaling.
fn scaling(slope: f64, inter: f64) -> (f64, f64) {
    if slope == 0.0 || !slope.is_finite() {
        (1.0, 0.0)
    } else {
        (slope, if inter.is_finite() { inter } else { 0.0 })
    }
}

/// A sample type stored on disk.
trait Sample: Copy + Send + Sync {
    const SIZE: usize;
    const INTEGER: bool;
    fn decode<const BE: bool>(b: &[u8]) -> Self;
    fn to_f64(self) -> f64;
    /// The value as a label when it is an integer in `0..=65535`.
    fn to_label(self) -> Option<u16>;
}

macro_rules! sample {
    ($t:ty, $int:expr) => {
        impl Sample for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            const INTEGER: bool = $int;
            #[inline(always)]
            fn decode<const BE: bool>(b: &[u8]) -> Self {
                let a = b.try_into().expect("chunk of the sample size");
                if BE {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            #[allow(irrefutable_let_patterns, clippy::unnecessary_fallible_conversions)]
            fn to_label(self) -> Option<u16> {
                if $int {
                    u16::try_from(self as i128).ok()
                } else {
                    None
                }
            }
        }
    };
}

sample!(u8, true);
sample!(i8, true);
sample!(i16, true);
sample!(u16, true);
sample!(i32, true);
sample!(u32, true);
sample!(i64, true);
sample!(u64, true);
sample!(f32, false);
sample!(f64, false);

fn convert(raw: &[u8], dt: DataType, big: bool, slope: f64, inter: f64, grid: Grid) -> Image {
    macro_rules! go {
        ($t:ty) => {
            if big {
                convert_as::<$t, true>(raw, slope, inter, grid)
            } else {
                convert_as::<$t, false>(raw, slope, inter, grid)
            }
        };
    }
    match dt {
        DataType::U8 => go!(u8),
        DataType::I8 => go!(i8),
        DataType::I16 => go!(i16),
        DataType::U16 => go!(u16),
        DataType::I32 => go!(i32),
        DataType::U32 => go!(u32),
        DataType::I64 => go!(i64),
        DataType::U64 => go!(u64),
        DataType::F32 => go!(f32),
        DataType::F64 => go!(f64),
    }
}

fn convert_as<T: Sample, const BE: bool>(raw: &[u8], slope: f64, inter: f64, grid: Grid) -> Image {
    let unscaled = slope == 1.0 && inter == 0.0;
    let labels = |v: Vec<u16>| Image::Labels(LabelMap::new(Volume::from_fortran_vec(grid, v)));
    if T::INTEGER && unscaled {
        if par_all::<T, BE>(raw, |v| v.to_label().is_some()) {
            return labels(par_map::<T, BE, _>(raw, |v| v.to_label().unwrap_or(0)));
        }
    } else {
        // Scaled integers, and float data: a segmentation saved as float32 (common from
        // SimpleITK and some viewers) is a label map when every value is a whole number
        // in 0..=65535 (NaN and fractions make it an intensity image).
        let scaled = move |v: T| slope * v.to_f64() + inter;
        let is_label = |s: f64| s.fract() == 0.0 && (0.0..=65535.0).contains(&s);
        if par_all::<T, BE>(raw, |v| is_label(scaled(v))) {
            return labels(par_map::<T, BE, _>(raw, |v| scaled(v) as u16));
        }
    }
    let values: Vec<f32> = if unscaled {
        par_map::<T, BE, _>(raw, |v| v.to_f64() as f32)
    } else {
        par_map::<T, BE, _>(raw, |v| (slope * v.to_f64() + inter) as f32)
    };
    Image::Scalar(Volume::from_fortran_vec(grid, values))
}

/// Samples per parallel work item.
const CONVERT_BLOCK: usize = 1 << 16;

/// True when `f` holds for every sample (parallel over blocks for large data).
fn par_all<T: Sample, const BE: bool>(raw: &[u8], f: impl Fn(T) -> bool + Sync) -> bool {
    use rayon::prelude::*;
    if raw.len() < 4 * CONVERT_BLOCK * T::SIZE {
        return raw.chunks_exact(T::SIZE).map(T::decode::<BE>).all(f);
    }
    raw.par_chunks(CONVERT_BLOCK * T::SIZE)
        .all(|block| block.chunks_exact(T::SIZE).map(T::decode::<BE>).all(&f))
}

/// Maps every sample through `f` (parallel for large data, output in order).
fn par_map<T: Sample, const BE: bool, O: Send>(raw: &[u8], f: impl Fn(T) -> O + Sync) -> Vec<O> {
    use rayon::prelude::*;
    if raw.len() < 4 * CONVERT_BLOCK * T::SIZE {
        return raw
            .chunks_exact(T::SIZE)
            .map(|c| f(T::decode::<BE>(c)))
            .collect();
    }
    raw.par_chunks_exact(T::SIZE)
        .with_min_len(CONVERT_BLOCK)
        .map(|c| f(T::decode::<BE>(c)))
        .collect()
}

// ---------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------

/// Encodes `data` in chunks of bytes to bound the temporary memory.
fn write_chunked<T: Copy>(
    w: &mut dyn Write,
    data: &[T],
    mut put: impl FnMut(&mut Vec<u8>, T),
) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(1 << 20);
    for chunk in data.chunks(1 << 17) {
        buf.clear();
        for &v in chunk {
            put(&mut buf, v);
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

fn write_impl(
    path: &Path,
    grid: &Grid,
    dt: DataType,
    data: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    grid.validate().map_err(|source| Error::Grid {
        path: path.to_path_buf(),
        source,
    })?;
    if !grid.is_uniform() {
        return Err(Error::Usage(format!(
            "{}: NIfTI stores one affine, and this grid keeps its slices at measured \
             (unevenly spaced) positions: resample the slice axis first",
            path.display()
        )));
    }
    for (a, &d) in grid.dims.iter().enumerate() {
        if d > i16::MAX as usize {
            return Err(Error::header(
                path,
                format!("dim[{}]", a + 1),
                format!("{d} exceeds {}, the NIfTI-1 limit", i16::MAX),
            ));
        }
    }
    let header = encode_header(grid, dt);
    let gz = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"));
    write_atomic(path, |w| {
        if gz {
            let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::new(GZIP_LEVEL));
            enc.write_all(&header)?;
            data(&mut enc)?;
            enc.finish()?;
        } else {
            w.write_all(&header)?;
            data(w)?;
        }
        Ok(())
    })
}

/// Builds a little-endian NIfTI-1 header plus the 4-byte empty extension flag (352 bytes).
fn encode_header(grid: &Grid, dt: DataType) -> [u8; 352] {
    let mut h = [0u8; 352];
    let mut put = |off: usize, bytes: &[u8]| h[off..off + bytes.len()].copy_from_slice(bytes);
    put(0, &(NIFTI1_SIZE as i32).to_le_bytes());
    put(38, b"r"); // regular
    let dims = [
        3,
        grid.dims[0] as i16,
        grid.dims[1] as i16,
        grid.dims[2] as i16,
        1,
        1,
        1,
        1,
    ];
    for (i, d) in dims.iter().enumerate() {
        put(40 + 2 * i, &d.to_le_bytes());
    }
    put(70, &dt.code().to_le_bytes());
    put(72, &((dt.size() * 8) as i16).to_le_bytes());

    // LPS → RAS.
    let flip = DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0));
    let lin = flip * grid.linear();
    let off = flip * grid.origin;
    let rot = flip * grid.direction;

    let gram = rot.transpose() * rot - DMat3::IDENTITY;
    let orthonormal = gram
        .to_cols_array()
        .iter()
        .all(|v| v.abs() < ORTHONORMAL_TOL);
    let qfac = if rot.determinant() < 0.0 { -1.0 } else { 1.0 };
    let pixdim = [
        qfac,
        grid.spacing[0],
        grid.spacing[1],
        grid.spacing[2],
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (i, p) in pixdim.iter().enumerate() {
        put(76 + 4 * i, &(*p as f32).to_le_bytes());
    }
    put(108, &352f32.to_le_bytes()); // vox_offset
    put(112, &1f32.to_le_bytes()); // scl_slope
    put(116, &0f32.to_le_bytes()); // scl_inter
    put(123, &[2u8]); // xyzt_units: mm
    let descrip = concat!("medsurf ", env!("CARGO_PKG_VERSION"));
    put(148, descrip.as_bytes());

    let qform_code: i16 = if orthonormal { 1 } else { 0 };
    put(252, &qform_code.to_le_bytes());
    put(254, &1i16.to_le_bytes()); // sform_code: scanner
    if orthonormal {
        let proper = DMat3::from_cols(rot.x_axis, rot.y_axis, qfac * rot.z_axis);
        let mut q = DQuat::from_mat3(&proper).normalize();
        if q.w < 0.0 {
            q = -q;
        }
        for (i, v) in [q.x, q.y, q.z].iter().enumerate() {
            put(256 + 4 * i, &(*v as f32).to_le_bytes());
        }
    }
    for (i, v) in off.to_array().iter().enumerate() {
        put(268 + 4 * i, &(*v as f32).to_le_bytes());
    }
    let rows = lin.transpose(); // columns of the transpose are the rows
    for (r, row) in [rows.x_axis, rows.y_axis, rows.z_axis].iter().enumerate() {
        let vals = [row.x, row.y, row.z, off[r]];
        for (c, v) in vals.iter().enumerate() {
            put(280 + 16 * r + 4 * c, &(*v as f32).to_le_bytes());
        }
    }
    put(344, NIFTI1_MAGIC);
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_rules() {
        assert_eq!(scaling(0.0, 5.0), (1.0, 0.0));
        assert_eq!(scaling(f64::NAN, 5.0), (1.0, 0.0));
        assert_eq!(scaling(2.0, f64::NAN), (2.0, 0.0));
        assert_eq!(scaling(2.0, -1.0), (2.0, -1.0));
    }

    #[test]
    fn labels_need_u16_range() {
        assert_eq!((-1i16).to_label(), None);
        assert_eq!(65535u32.to_label(), Some(65535));
        assert_eq!(65536u32.to_label(), None);
        assert_eq!(1.0f32.to_label(), None);
    }
}
