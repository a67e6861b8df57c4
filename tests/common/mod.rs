//! Shared test helpers: NIfTI-1 files assembled field by field, so tests can
//! break any part of them.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};

/// A NIfTI-1 file assembled field by field, so tests can break any part.
#[derive(Clone)]
pub struct RawNifti {
    pub big: bool,
    pub sizeof_hdr: i32,
    pub dim: [i16; 8],
    pub datatype: i16,
    pub pixdim: [f32; 8],
    pub vox_offset: f32,
    pub scl: (f32, f32),
    pub xyzt_units: u8,
    pub qform_code: i16,
    pub sform_code: i16,
    pub quatern: [f32; 3],
    pub qoffset: [f32; 3],
    pub srow: [[f32; 4]; 3],
    pub magic: [u8; 4],
    /// Bytes between the header's 348 and `vox_offset` (extension flag etc.).
    pub gap: Vec<u8>,
    pub data: Vec<u8>,
}

impl RawNifti {
    /// A 3-D image with no orientation (both codes 0, unit pixdim).
    pub fn new(dims: [i16; 3], datatype: i16, data: Vec<u8>, big: bool) -> RawNifti {
        RawNifti {
            big,
            sizeof_hdr: 348,
            dim: [3, dims[0], dims[1], dims[2], 1, 1, 1, 1],
            datatype,
            pixdim: [1.0; 8],
            vox_offset: 352.0,
            scl: (1.0, 0.0),
            xyzt_units: 2,
            qform_code: 0,
            sform_code: 0,
            quatern: [0.0; 3],
            qoffset: [0.0; 3],
            srow: [[0.0; 4]; 3],
            magic: *b"n+1\0",
            gap: vec![0; 4],
            data,
        }
    }

    pub fn bytes(&self) -> Vec<u8> {
        let mut h = vec![0u8; 348];
        let big = self.big;
        let mut put = |at: usize, b: Vec<u8>| h[at..at + b.len()].copy_from_slice(&b);
        let i16b = |v: i16| {
            if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
            .to_vec()
        };
        let f32b = |v: f32| {
            if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
            .to_vec()
        };
        put(
            0,
            if big {
                self.sizeof_hdr.to_be_bytes()
            } else {
                self.sizeof_hdr.to_le_bytes()
            }
            .to_vec(),
        );
        for (i, d) in self.dim.iter().enumerate() {
            put(40 + 2 * i, i16b(*d));
        }
        put(70, i16b(self.datatype));
        put(72, i16b(bitpix(self.datatype)));
        for (i, p) in self.pixdim.iter().enumerate() {
            put(76 + 4 * i, f32b(*p));
        }
        put(108, f32b(self.vox_offset));
        put(112, f32b(self.scl.0));
        put(116, f32b(self.scl.1));
        put(123, vec![self.xyzt_units]);
        put(252, i16b(self.qform_code));
        put(254, i16b(self.sform_code));
        for (i, v) in self.quatern.iter().chain(&self.qoffset).enumerate() {
            put(256 + 4 * i, f32b(*v));
        }
        for (r, row) in self.srow.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                put(280 + 16 * r + 4 * c, f32b(*v));
            }
        }
        put(344, self.magic.to_vec());
        let mut out = h;
        out.extend_from_slice(&self.gap);
        out.extend_from_slice(&self.data);
        out
    }

    pub fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(name);
        fs::write(&path, self.bytes()).unwrap();
        path
    }
}

pub fn bitpix(code: i16) -> i16 {
    match code {
        2 | 256 => 8,
        4 | 512 => 16,
        8 | 16 | 768 => 32,
        1024 | 1280 | 64 | 32 => 64,
        128 => 24,
        _ => 0,
    }
}

/// Encodes `values` as datatype `code` in the given byte order.
pub fn encode(code: i16, values: &[f64], big: bool) -> Vec<u8> {
    macro_rules! enc {
        ($t:ty) => {
            values
                .iter()
                .flat_map(|&v| {
                    if big {
                        (v as $t).to_be_bytes()
                    } else {
                        (v as $t).to_le_bytes()
                    }
                })
                .collect()
        };
    }
    match code {
        2 => enc!(u8),
        256 => enc!(i8),
        4 => enc!(i16),
        512 => enc!(u16),
        8 => enc!(i32),
        768 => enc!(u32),
        1024 => enc!(i64),
        1280 => enc!(u64),
        16 => enc!(f32),
        64 => enc!(f64),
        _ => panic!("no encoder for {code}"),
    }
}

pub const INT_CODES: [i16; 8] = [2, 256, 4, 512, 8, 768, 1024, 1280];

/// 3x2x2 voxels holding every internal label.
pub const DIMS: [i16; 3] = [3, 2, 2];
pub const LABELS: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 0, 7, 3, 1];

pub fn labels_f64() -> Vec<f64> {
    LABELS.iter().map(|&l| l as f64).collect()
}

pub fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

