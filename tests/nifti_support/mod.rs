//! Test-side NIfTI header builder, written from the published field layout, independent
//! of the library's reader.
#![allow(dead_code)]

/// The header fields the tests set; everything else is zero.
#[derive(Debug, Clone)]
pub struct Hdr {
    /// 1 or 2.
    pub version: u8,
    pub big_endian: bool,
    pub dim: [i64; 8],
    pub datatype: i16,
    pub bitpix: i16,
    pub pixdim: [f64; 8],
    pub vox_offset: f64,
    pub scl_slope: f64,
    pub scl_inter: f64,
    pub qform_code: i32,
    pub sform_code: i32,
    pub quatern: [f64; 3],
    pub qoffset: [f64; 3],
    pub srow: [[f64; 4]; 3],
}

impl Hdr {
    /// A 3-D header with identity-ish defaults (no affine codes, pixdim 1).
    pub fn new(version: u8, dims: [i64; 3], datatype: i16, bitpix: i16) -> Self {
        Hdr {
            version,
            big_endian: false,
            dim: [3, dims[0], dims[1], dims[2], 1, 1, 1, 1],
            datatype,
            bitpix,
            pixdim: [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            vox_offset: if version == 1 { 352.0 } else { 544.0 },
            scl_slope: 1.0,
            scl_inter: 0.0,
            qform_code: 0,
            sform_code: 0,
            quatern: [0.0; 3],
            qoffset: [0.0; 3],
            srow: [[0.0; 4]; 3],
        }
    }

    fn size(&self) -> usize {
        if self.version == 1 {
            348
        } else {
            540
        }
    }

    /// Header bytes (348 or 540).
    pub fn bytes(&self) -> Vec<u8> {
        let mut b = vec![0u8; self.size()];
        let be = self.big_endian;
        let mut put = |off: usize, le: &[u8]| {
            let mut v = le.to_vec();
            if be {
                v.reverse();
            }
            b[off..off + v.len()].copy_from_slice(&v);
        };
        if self.version == 1 {
            put(0, &348i32.to_le_bytes());
            for i in 0..8 {
                put(40 + 2 * i, &(self.dim[i] as i16).to_le_bytes());
            }
            put(70, &self.datatype.to_le_bytes());
            put(72, &self.bitpix.to_le_bytes());
            for i in 0..8 {
                put(76 + 4 * i, &(self.pixdim[i] as f32).to_le_bytes());
            }
            put(108, &(self.vox_offset as f32).to_le_bytes());
            put(112, &(self.scl_slope as f32).to_le_bytes());
            put(116, &(self.scl_inter as f32).to_le_bytes());
            put(252, &(self.qform_code as i16).to_le_bytes());
            put(254, &(self.sform_code as i16).to_le_bytes());
            for i in 0..3 {
                put(256 + 4 * i, &(self.quatern[i] as f32).to_le_bytes());
                put(268 + 4 * i, &(self.qoffset[i] as f32).to_le_bytes());
            }
            for r in 0..3 {
                for c in 0..4 {
                    put(
                        280 + 16 * r + 4 * c,
                        &(self.srow[r][c] as f32).to_le_bytes(),
                    );
                }
            }
        } else {
            put(0, &540i32.to_le_bytes());
            put(12, &self.datatype.to_le_bytes());
            put(14, &self.bitpix.to_le_bytes());
            for i in 0..8 {
                put(16 + 8 * i, &self.dim[i].to_le_bytes());
                put(104 + 8 * i, &self.pixdim[i].to_le_bytes());
            }
            put(168, &(self.vox_offset as i64).to_le_bytes());
            put(176, &self.scl_slope.to_le_bytes());
            put(184, &self.scl_inter.to_le_bytes());
            put(344, &self.qform_code.to_le_bytes());
            put(348, &self.sform_code.to_le_bytes());
            for i in 0..3 {
                put(352 + 8 * i, &self.quatern[i].to_le_bytes());
                put(376 + 8 * i, &self.qoffset[i].to_le_bytes());
            }
            for r in 0..3 {
                for c in 0..4 {
                    put(400 + 32 * r + 8 * c, &self.srow[r][c].to_le_bytes());
                }
            }
        }
        // Magic is a byte string: never swapped.
        if self.version == 1 {
            b[344..348].copy_from_slice(b"n+1\0");
        } else {
            b[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
        }
        b
    }

    /// A whole file: header, zero padding up to `vox_offset`, then `data` (already in the
    /// header's byte order).
    pub fn file(&self, data: &[u8]) -> Vec<u8> {
        let mut f = self.bytes();
        f.resize(self.vox_offset as usize, 0);
        f.extend_from_slice(data);
        f
    }
}

/// Samples to bytes in the requested byte order.
pub fn i16_bytes(v: &[i16], big: bool) -> Vec<u8> {
    v.iter()
        .flat_map(|x| {
            if big {
                x.to_be_bytes()
            } else {
                x.to_le_bytes()
            }
        })
        .collect()
}

/// Samples to bytes in the requested byte order.
pub fn f32_bytes(v: &[f32], big: bool) -> Vec<u8> {
    v.iter()
        .flat_map(|x| {
            if big {
                x.to_be_bytes()
            } else {
                x.to_le_bytes()
            }
        })
        .collect()
}

/// Samples to bytes in the requested byte order.
pub fn u16_bytes(v: &[u16], big: bool) -> Vec<u8> {
    v.iter()
        .flat_map(|x| {
            if big {
                x.to_be_bytes()
            } else {
                x.to_le_bytes()
            }
        })
        .collect()
}

/// gzip-compresses bytes.
pub fn gzip(data: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

/// Relative closeness: `|a - b| <= tol * max(1, |a|, |b|)`.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}
