//! NIfTI-1 label maps, read and written by hand (no NIfTI crate), so that
//! every way a file can be unusable is caught here with a message that names
//! the file and the cause.
//!
//! # What the reader accepts
//! - Single-file NIfTI-1 (`n+1\0` magic), plain or gzip-compressed. Gzip is
//!   recognised by its magic bytes `1f 8b`, never by the file name, because
//!   misnamed files are common. Two-file NIfTI (`ni1\0`, `.hdr`/`.img`) is
//!   rejected with a hint to convert it: supporting it would mean a second
//!   file, and label maps in the wild are single files. NIfTI-2 and Analyze
//!   7.5 are rejected by name.
//! - Little- and big-endian headers, recognised by `sizeof_hdr` (348 or its
//!   byte swap); the voxel data use the header's byte order.
//! - Exactly three spatial dimensions: `dim[0] = 3`, or more when every extra
//!   dimension is 1 (many writers add a singleton time axis). A genuine 4-D
//!   series is an error, since picking one volume silently would be a guess.
//! - Every integer datatype (uint8/16/32/64, int8/16/32/64), and float32 /
//!   float64 only when every value is integral: label maps saved as floats are
//!   common, a fractional value means the file is not a label map (an
//!   intensity image, or one resampled with interpolation). Complex, RGB(A),
//!   1-bit, float128 and unknown codes are rejected by name.
//! - `scl_slope`/`scl_inter` are applied as nibabel does: when the slope is
//!   finite and non-zero (a scaled value must still be integral).
//! - `vox_offset` 0 means "right after the header" (old writers leave it
//!   unset, nibabel treats it so); any other value below 352 is an error.
//!   Header extensions are skipped.
//!
//! File values are converted to internal labels through a
//! [`LabelConvention`]; all values outside it are reported together, with
//! their voxel counts and a hint at the convention that would fit.
//!
//! # Affine
//! As nibabel's `get_best_affine`: the sform when `sform_code > 0`, else the
//! qform when `qform_code > 0` (quaternion with `a = sqrt(1 - b² - c² - d²)`,
//! set to 0 when within nibabel's threshold or negative, `qfac = pixdim[0]`
//! with 0 read as 1), else `diag(pixdim[1..3])` with zero offset. This last
//! fallback is NIfTI-1's "method 1"; nibabel instead centres the grid and
//! flips x (Analyze convention). Neither is meaningful for a file without
//! orientation; the NIfTI one is what the standard specifies.
//! [`NiftiHeader::affine`] is in the file's spatial unit; the map's affine
//! is in mm (metres and micrometres, `xyzt_units` 1 and 3, are converted;
//! unknown is taken as mm).
//!
//! # What the writer produces
//! `.nii.gz` when the name ends in `.gz`, else `.nii`; uint8 when every file
//! value fits, else int16; `xyzt_units` mm; `intent_code` NIFTI_INTENT_LABEL;
//! sform (code 1) holding the affine, and qform (code 1) from the rotation of
//! the affine's polar decomposition, with `qfac = -1` for a left-handed
//! affine (nibabel's `set_qform`). Output is byte-identical for identical
//! input (gzip mtime 0, no file name, fixed level) and written atomically
//! (temporary file in the same directory, then rename).

use std::collections::HashMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Read, Seek, Write};
use std::path::Path;

use flate2::read::MultiGzDecoder;
use flate2::{Compression, GzBuilder};
use nalgebra::{Matrix3, Matrix4};
use rayon::prelude::*;

use super::LabelMap;
use crate::base::anatomy::{LabelConvention, Structure};
use crate::base::error::{Error, Result};

/// `sizeof_hdr` of NIfTI-1.
const HEADER_SIZE: usize = 348;
/// Header plus the 4-byte extension flag: the smallest single-file data offset.
const SINGLE_VOX_OFFSET: usize = 352;
const NIFTI2_HEADER_SIZE: i32 = 540;
const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];
/// NIFTI_INTENT_LABEL: voxel values are indices into a label set.
const INTENT_LABEL: i16 = 1002;
/// gzip level of written files; fixed so output is reproducible.
const GZIP_LEVEL: u32 = 6;
/// Voxels per parallel work item when converting data.
const CHUNK_VOXELS: usize = 1 << 20;
/// Offending values listed in an error message.
const MAX_LISTED_VALUES: usize = 10;

/// The voxel datatypes a label map may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Datatype {
    Uint8,
    Int8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Int64,
    Uint64,
    Float32,
    Float64,
}

impl Datatype {
    pub const ALL: [Datatype; 10] = [
        Datatype::Uint8,
        Datatype::Int8,
        Datatype::Int16,
        Datatype::Uint16,
        Datatype::Int32,
        Datatype::Uint32,
        Datatype::Int64,
        Datatype::Uint64,
        Datatype::Float32,
        Datatype::Float64,
    ];

    /// The NIfTI `datatype` code.
    pub fn code(self) -> i16 {
        match self {
            Datatype::Uint8 => 2,
            Datatype::Int16 => 4,
            Datatype::Int32 => 8,
            Datatype::Float32 => 16,
            Datatype::Float64 => 64,
            Datatype::Int8 => 256,
            Datatype::Uint16 => 512,
            Datatype::Uint32 => 768,
            Datatype::Int64 => 1024,
            Datatype::Uint64 => 1280,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Datatype::Uint8 => "uint8",
            Datatype::Int8 => "int8",
            Datatype::Int16 => "int16",
            Datatype::Uint16 => "uint16",
            Datatype::Int32 => "int32",
            Datatype::Uint32 => "uint32",
            Datatype::Int64 => "int64",
            Datatype::Uint64 => "uint64",
            Datatype::Float32 => "float32",
            Datatype::Float64 => "float64",
        }
    }

    /// Bytes per voxel.
    pub fn size(self) -> usize {
        match self {
            Datatype::Uint8 | Datatype::Int8 => 1,
            Datatype::Int16 | Datatype::Uint16 => 2,
            Datatype::Int32 | Datatype::Uint32 | Datatype::Float32 => 4,
            Datatype::Int64 | Datatype::Uint64 | Datatype::Float64 => 8,
        }
    }

    pub fn is_float(self) -> bool {
        matches!(self, Datatype::Float32 | Datatype::Float64)
    }

    /// The datatype for a code, or why the code cannot hold labels.
    pub fn from_code(code: i16) -> std::result::Result<Datatype, String> {
        if let Some(d) = Datatype::ALL.into_iter().find(|d| d.code() == code) {
            return Ok(d);
        }
        let what = match code {
            1 => "binary (1 bit per voxel)",
            32 => "complex64",
            128 => "RGB24",
            1536 => "float128",
            1792 => "complex128",
            2048 => "complex256",
            2304 => "RGBA32",
            _ => return Err(format!("unknown datatype code {code}")),
        };
        Err(format!(
            "datatype {code} ({what}) cannot hold a label map; integer types, or floats with integral values, are accepted"
        ))
    }
}

/// Where [`NiftiHeader::affine`] came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AffineSource {
    Sform,
    Qform,
    /// Neither code set: `diag(pixdim[1..3])`, zero offset.
    Pixdim,
}

/// The parts of a NIfTI-1 header a label map needs, already validated.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    /// Header and data are big-endian.
    pub big_endian: bool,
    /// The file is gzip-compressed.
    pub gzipped: bool,
    /// Raw `dim[0..8]`.
    pub dim: [i16; 8],
    /// Voxels along i, j, k (`dim[1..3]`).
    pub dims: [usize; 3],
    pub datatype: Datatype,
    pub bitpix: i16,
    /// Raw `pixdim[0..8]` (`pixdim[0]` is qfac).
    pub pixdim: [f32; 8],
    /// Byte offset of the voxel data (`vox_offset`, 0 read as 352).
    pub vox_offset: usize,
    pub scl_slope: f32,
    pub scl_inter: f32,
    pub xyzt_units: u8,
    pub intent_code: i16,
    pub qform_code: i16,
    pub sform_code: i16,
    /// Quaternion b, c, d.
    pub quatern: [f32; 3],
    pub qoffset: [f32; 3],
    pub srow: [[f32; 4]; 3],
    pub descrip: String,
    pub affine_source: AffineSource,
    /// Voxel index -> world, in the file's spatial unit (see the module docs).
    pub affine: Matrix4<f64>,
}

impl NiftiHeader {
    pub fn voxel_count(&self) -> usize {
        self.dims.iter().product()
    }

    /// Bytes of voxel data the header announces.
    pub fn data_bytes(&self) -> usize {
        self.voxel_count() * self.datatype.size()
    }

    /// `(slope, intercept)` to apply, or `None` when values are used as
    /// stored (slope 0 or not finite, as nibabel; or exactly (1, 0)).
    pub fn scaling(&self) -> Option<(f64, f64)> {
        let (m, b) = (self.scl_slope as f64, self.scl_inter as f64);
        if m == 0.0 || !m.is_finite() || (m == 1.0 && b == 0.0) {
            None
        } else {
            Some((m, b))
        }
    }

    /// Millimetres per unit of the file's spatial unit (`xyzt_units & 7`).
    pub fn spatial_unit_mm(&self) -> f64 {
        match self.xyzt_units & 0x07 {
            1 => 1000.0, // metre
            3 => 0.001,  // micrometre
            _ => 1.0,    // mm, or unknown (taken as mm)
        }
    }

    /// [`Self::affine`] converted to mm: the map's voxel-to-world affine.
    pub fn affine_mm(&self) -> Matrix4<f64> {
        let mut a = self.affine;
        let s = self.spatial_unit_mm();
        if s != 1.0 {
            for r in 0..3 {
                for c in 0..4 {
                    a[(r, c)] *= s;
                }
            }
        }
        a
    }

    /// Voxel size along i, j, k in the file's unit: `|pixdim[1..3]|`.
    pub fn spacing(&self) -> [f64; 3] {
        [1, 2, 3].map(|i| (self.pixdim[i] as f64).abs())
    }

    /// The sform rows as an affine (whatever `sform_code` says).
    pub fn sform_affine(&self) -> Matrix4<f64> {
        let mut a = Matrix4::identity();
        for r in 0..3 {
            for c in 0..4 {
                a[(r, c)] = self.srow[r][c] as f64;
            }
        }
        a
    }

    /// The qform as an affine (whatever `qform_code` says), as nibabel's
    /// `get_qform`.
    pub fn qform_affine(&self) -> Matrix4<f64> {
        let [b, c, d] = self.quatern.map(|x| x as f64);
        let rot = quaternion_to_rotation(quaternion_a(b, c, d), b, c, d);
        let qfac = if self.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let zoom = [
            self.pixdim[1] as f64,
            self.pixdim[2] as f64,
            self.pixdim[3] as f64 * qfac,
        ];
        let mut a = Matrix4::identity();
        for r in 0..3 {
            for col in 0..3 {
                // `+ 0.0` turns the -0.0 of products with zero into 0.0.
                a[(r, col)] = rot[(r, col)] * zoom[col] + 0.0;
            }
            a[(r, 3)] = self.qoffset[r] as f64;
        }
        a
    }

    /// `diag(pixdim[1..3])` with zero offset (NIfTI-1 method 1).
    pub fn pixdim_affine(&self) -> Matrix4<f64> {
        let mut a = Matrix4::identity();
        for ax in 0..3 {
            a[(ax, ax)] = self.pixdim[ax + 1] as f64;
        }
        a
    }
}

/// The quaternion's real part from b, c, d, as nibabel's `fillpositive`
/// with the float32 threshold; a negative remainder (nibabel raises) is
/// clamped to 0.
fn quaternion_a(b: f64, c: f64, d: f64) -> f64 {
    let w2 = 1.0 - (b * b + c * c + d * d);
    if w2.abs() < 3.0 * f32::EPSILON as f64 || w2 < 0.0 {
        0.0
    } else {
        w2.sqrt()
    }
}

/// Rotation matrix of a quaternion, normalising a non-unit one (nibabel's
/// `quat2mat`).
fn quaternion_to_rotation(a: f64, b: f64, c: f64, d: f64) -> Matrix3<f64> {
    let n = a * a + b * b + c * c + d * d;
    if n < f64::EPSILON {
        return Matrix3::identity();
    }
    let s = 2.0 / n;
    let (x, y, z) = (b * s, c * s, d * s);
    let (wx, wy, wz) = (a * x, a * y, a * z);
    let (xx, xy, xz) = (b * x, b * y, b * z);
    let (yy, yz, zz) = (c * y, c * z, d * z);
    Matrix3::new(
        1.0 - (yy + zz),
        xy - wz,
        xz + wy,
        xy + wz,
        1.0 - (xx + zz),
        yz - wx,
        xz - wy,
        yz + wx,
        1.0 - (xx + yy),
    )
}

// ---------------------------------------------------------------------------
// Reading

/// Reads a label map, converting file values to internal labels through
/// `convention`. The map's affine is in mm.
pub fn read_label_map(path: &Path, convention: LabelConvention) -> Result<LabelMap> {
    let raw = fs::read(path).map_err(|e| Error::io(path, e))?;
    label_map_from_bytes(path, raw, convention)
}

/// [`read_label_map`] on a file's bytes already in memory (an embedded
/// map); `path` names it in messages.
pub fn label_map_from_bytes(
    path: &Path,
    raw: Vec<u8>,
    convention: LabelConvention,
) -> Result<LabelMap> {
    let (bytes, gzipped) = inflate_file_bytes(path, raw)?;
    let hdr = parse_header(path, &bytes, gzipped)?;
    let data = voxel_bytes(path, &hdr, &bytes)?;
    let lut = InternalLut::new(convention);
    let mut labels = vec![0u8; hdr.voxel_count()];
    let tally = decode_into(&hdr, data, &mut labels, &|v| lut.get(v));
    check_integral(path, &hdr, &tally)?;
    check_in_convention(path, convention, &tally, &labels)?;
    Ok(LabelMap {
        dims: hdr.dims,
        data: labels,
        affine: hdr.affine_mm(),
    })
}

/// Reads and validates the header only (the voxel data are not read, so a
/// truncated data block is not detected here).
pub fn read_header(path: &Path) -> Result<NiftiHeader> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut head = Vec::with_capacity(SINGLE_VOX_OFFSET);
    (&mut file)
        .take(SINGLE_VOX_OFFSET as u64)
        .read_to_end(&mut head)
        .map_err(|e| Error::io(path, e))?;
    if head.is_empty() {
        return Err(Error::format(path, "file is empty (0 bytes)"));
    }
    let gzipped = head.starts_with(&GZIP_MAGIC);
    if gzipped {
        file.rewind().map_err(|e| Error::io(path, e))?;
        head.clear();
        MultiGzDecoder::new(io::BufReader::with_capacity(1 << 16, file))
            .take(SINGLE_VOX_OFFSET as u64)
            .read_to_end(&mut head)
            .map_err(|e| gzip_error(path, e))?;
    }
    parse_header(path, &head, gzipped)
}

/// The header and every voxel's integral file value (after scaling), x
/// fastest, without any label convention: for inspecting unknown files.
pub fn read_values(path: &Path) -> Result<(NiftiHeader, Vec<i64>)> {
    let (bytes, gzipped) = read_file_bytes(path)?;
    let hdr = parse_header(path, &bytes, gzipped)?;
    let data = voxel_bytes(path, &hdr, &bytes)?;
    let mut values = vec![0i64; hdr.voxel_count()];
    let tally = decode_into(&hdr, data, &mut values, &Some);
    check_integral(path, &hdr, &tally)?;
    Ok((hdr, values))
}

/// The whole file, decompressed when it starts with the gzip magic. A
/// gzip stream is inflated into memory only as far as its header says the
/// voxel data reach (checked against [`MAX_DATA_BYTES`] first); the rest is
/// read to its end, so every member's CRC is still checked, but into no
/// buffer and for at most [`MAX_TRAILING_BYTES`]: a small header followed
/// by gigabytes of compressed zeros is a clear error, not an allocation.
fn read_file_bytes(path: &Path) -> Result<(Vec<u8>, bool)> {
    let raw = fs::read(path).map_err(|e| Error::io(path, e))?;
    inflate_file_bytes(path, raw)
}

/// The decompression half of [`read_file_bytes`].
fn inflate_file_bytes(path: &Path, raw: Vec<u8>) -> Result<(Vec<u8>, bool)> {
    if raw.is_empty() {
        return Err(Error::format(path, "file is empty (0 bytes)"));
    }
    if !raw.starts_with(&GZIP_MAGIC) {
        return Ok((raw, false));
    }
    let mut head = Vec::with_capacity(SINGLE_VOX_OFFSET);
    MultiGzDecoder::new(&raw[..])
        .take(SINGLE_VOX_OFFSET as u64)
        .read_to_end(&mut head)
        .map_err(|e| gzip_error(path, e))?;
    let hdr = parse_header(path, &head, true)?;
    let end = data_end(path, &hdr)?;
    let mut gz = MultiGzDecoder::new(&raw[..]);
    let mut out = Vec::with_capacity(end.min(gzip_size_hint(&raw).max(SINGLE_VOX_OFFSET)));
    (&mut gz)
        .take(end as u64)
        .read_to_end(&mut out)
        .map_err(|e| gzip_error(path, e))?;
    let trailing = io::copy(&mut (&mut gz).take(MAX_TRAILING_BYTES + 1), &mut io::sink())
        .map_err(|e| gzip_error(path, e))?;
    if trailing > MAX_TRAILING_BYTES {
        return Err(Error::format(
            path,
            format!(
                "the gzip stream holds more than {} MiB beyond the voxel data its header announces ({end} bytes): not a NIfTI file as written",
                MAX_TRAILING_BYTES >> 20
            ),
        ));
    }
    Ok((out, true))
}

/// Decompressed bytes accepted after the voxel data (e.g. padding).
pub const MAX_TRAILING_BYTES: u64 = 64 << 20;

/// Largest voxel data block (bytes) a file may announce: 4 GiB, e.g. a
/// 1024^3 int32 grid, far beyond any cardiac label map.
pub const MAX_DATA_BYTES: usize = 4 << 30;

/// Where the voxel data end (offset + size), checked before allocating.
fn data_end(path: &Path, hdr: &NiftiHeader) -> Result<usize> {
    let size = hdr
        .dims
        .iter()
        .try_fold(hdr.datatype.size(), |acc, &d| acc.checked_mul(d))
        .filter(|&n| n <= MAX_DATA_BYTES);
    match size.and_then(|n| n.checked_add(hdr.vox_offset)) {
        Some(end) => Ok(end),
        None => Err(Error::format(
            path,
            format!(
                "the header announces {:?} {} voxels, more than the {} GiB of voxel data this reader accepts",
                hdr.dims,
                hdr.datatype.name(),
                MAX_DATA_BYTES >> 30
            ),
        )),
    }
}

/// Capacity for the decompressed data: the gzip trailer's ISIZE (size mod
/// 2^32), bounded by deflate's maximum ratio so a corrupt trailer cannot
/// reserve absurd memory.
fn gzip_size_hint(gz: &[u8]) -> usize {
    let isize = match gz.len().checked_sub(4) {
        Some(at) => u32::from_le_bytes(gz[at..].try_into().unwrap()) as usize,
        None => 0,
    };
    isize.min(gz.len().saturating_mul(1032))
}

fn gzip_error(path: &Path, e: io::Error) -> Error {
    Error::format(path, format!("gzip stream is truncated or corrupt ({e})"))
}

/// Little-endian or big-endian field access into a header block.
struct Fields<'a> {
    b: &'a [u8],
    big: bool,
}

impl Fields<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> [u8; N] {
        self.b[at..at + N].try_into().unwrap()
    }
    fn i16(&self, at: usize) -> i16 {
        let v = self.bytes(at);
        if self.big {
            i16::from_be_bytes(v)
        } else {
            i16::from_le_bytes(v)
        }
    }
    fn f32(&self, at: usize) -> f32 {
        let v = self.bytes(at);
        if self.big {
            f32::from_be_bytes(v)
        } else {
            f32::from_le_bytes(v)
        }
    }
    fn f32s<const N: usize>(&self, at: usize) -> [f32; N] {
        std::array::from_fn(|i| self.f32(at + 4 * i))
    }
}

/// Parses and validates a header from the start of the (decompressed) file.
fn parse_header(path: &Path, bytes: &[u8], gzipped: bool) -> Result<NiftiHeader> {
    let fail = |reason: String| Error::format(path, reason);
    let after = if gzipped { " after decompression" } else { "" };
    if bytes.is_empty() {
        return Err(fail(format!("file is empty{after} (0 bytes)")));
    }
    if bytes.len() < HEADER_SIZE {
        return Err(fail(format!(
            "file is too short for a NIfTI-1 header: {} bytes{after}, need {HEADER_SIZE}",
            bytes.len()
        )));
    }
    let big = detect_byte_order(bytes).map_err(fail)?;
    check_magic(bytes).map_err(fail)?;
    let f = Fields { b: bytes, big };
    let dim: [i16; 8] = std::array::from_fn(|i| f.i16(40 + 2 * i));
    let dims = check_dims(&dim).map_err(fail)?;
    let datatype = Datatype::from_code(f.i16(70)).map_err(fail)?;
    let vox_offset = check_vox_offset(f.f32(108)).map_err(fail)?;
    let (scl_slope, scl_inter) = (f.f32(112), f.f32(116));
    if scl_slope.is_finite() && scl_slope != 0.0 && !scl_inter.is_finite() {
        return Err(fail(format!(
            "scl_slope is {scl_slope} but scl_inter is {scl_inter} (not finite)"
        )));
    }
    let srow = [f.f32s::<4>(280), f.f32s::<4>(296), f.f32s::<4>(312)];
    let descrip = String::from_utf8_lossy(&bytes[148..228])
        .split('\0')
        .next()
        .unwrap_or("")
        .trim()
        .to_string();
    let mut hdr = NiftiHeader {
        big_endian: big,
        gzipped,
        dim,
        dims,
        datatype,
        bitpix: f.i16(72),
        pixdim: f.f32s::<8>(76),
        vox_offset,
        scl_slope,
        scl_inter,
        xyzt_units: bytes[123],
        intent_code: f.i16(68),
        qform_code: f.i16(252),
        sform_code: f.i16(254),
        quatern: f.f32s::<3>(256),
        qoffset: f.f32s::<3>(268),
        srow,
        descrip,
        affine_source: AffineSource::Pixdim,
        affine: Matrix4::identity(),
    };
    let (source, affine) = best_affine(&hdr).map_err(fail)?;
    hdr.affine_source = source;
    hdr.affine = affine;
    Ok(hdr)
}

/// `Ok(true)` for big-endian, from `sizeof_hdr`.
fn detect_byte_order(bytes: &[u8]) -> std::result::Result<bool, String> {
    let le = i32::from_le_bytes(bytes[0..4].try_into().unwrap());
    if le == HEADER_SIZE as i32 {
        return Ok(false);
    }
    if le.swap_bytes() == HEADER_SIZE as i32 {
        return Ok(true);
    }
    if le == NIFTI2_HEADER_SIZE || le.swap_bytes() == NIFTI2_HEADER_SIZE {
        return Err("this is a NIfTI-2 file (sizeof_hdr 540); only NIfTI-1 is supported".into());
    }
    Err(format!(
        "not a NIfTI-1 file: sizeof_hdr is {le} (expected {HEADER_SIZE}, in either byte order)"
    ))
}

fn check_magic(bytes: &[u8]) -> std::result::Result<(), String> {
    match &bytes[344..348] {
        b"n+1\0" => Ok(()),
        b"ni1\0" => Err("two-file NIfTI-1 (magic 'ni1', a .hdr/.img pair) is not supported; \
             convert it to a single .nii or .nii.gz file (e.g. with nibabel: nib.save(nib.load(f), 'out.nii.gz'))"
            .into()),
        m => Err(format!(
            "wrong magic \"{}\" at byte 344 (expected \"n+1\\0\"): not a single-file NIfTI-1 image \
             (an Analyze 7.5 .hdr has no magic)",
            m.escape_ascii()
        )),
    }
}

/// The three spatial dimensions, after checking that any further
/// dimensions are singletons.
fn check_dims(dim: &[i16; 8]) -> std::result::Result<[usize; 3], String> {
    let n = dim[0];
    if !(1..=7).contains(&n) {
        return Err(format!("dim[0] = {n} is invalid (must be 1 to 7)"));
    }
    if n < 3 {
        return Err(format!(
            "image is {n}-D (dim[0] = {n}); a label map must be 3-D"
        ));
    }
    for (i, &d) in dim.iter().enumerate().take(n as usize + 1).skip(1) {
        if d < 1 {
            return Err(format!(
                "dim[{i}] = {d}: every dimension must be at least 1"
            ));
        }
    }
    if n >= 4 && dim[4] > 1 {
        return Err(format!(
            "image is 4-D with {} volumes (dim[4] = {}); a label map must be a single 3-D volume",
            dim[4], dim[4]
        ));
    }
    if let Some(i) = (5..=n as usize).find(|&i| dim[i] > 1) {
        return Err(format!(
            "image has {n} dimensions with dim[{i}] = {}; only 3-D label maps (extra dimensions of size 1) are accepted",
            dim[i]
        ));
    }
    Ok([dim[1] as usize, dim[2] as usize, dim[3] as usize])
}

fn check_vox_offset(v: f32) -> std::result::Result<usize, String> {
    if !v.is_finite() || v < 0.0 || v.fract() != 0.0 {
        return Err(format!(
            "vox_offset {v} is not a non-negative whole number of bytes"
        ));
    }
    if v as f64 > MAX_DATA_BYTES as f64 {
        return Err(format!(
            "vox_offset {v} is beyond any file this reader accepts ({} GiB of voxel data)",
            MAX_DATA_BYTES >> 30
        ));
    }
    match v as usize {
        0 => Ok(SINGLE_VOX_OFFSET),
        o if o < SINGLE_VOX_OFFSET => Err(format!(
            "vox_offset {o} points inside the header (single-file NIfTI-1 data start at byte {SINGLE_VOX_OFFSET} or later)"
        )),
        o => Ok(o),
    }
}

/// nibabel's choice of affine, checked to be finite and invertible.
fn best_affine(hdr: &NiftiHeader) -> std::result::Result<(AffineSource, Matrix4<f64>), String> {
    let (source, affine) = if hdr.sform_code > 0 {
        (AffineSource::Sform, hdr.sform_affine())
    } else if hdr.qform_code > 0 {
        if let Some(i) = (1..=3).find(|&i| hdr.pixdim[i] < 0.0) {
            return Err(format!(
                "qform is used but pixdim[{i}] = {} is negative",
                hdr.pixdim[i]
            ));
        }
        (AffineSource::Qform, hdr.qform_affine())
    } else {
        (AffineSource::Pixdim, hdr.pixdim_affine())
    };
    let det = affine.fixed_view::<3, 3>(0, 0).determinant();
    if affine.iter().any(|x| !x.is_finite()) || det == 0.0 || !det.is_finite() {
        let what = match source {
            AffineSource::Sform => "sform",
            AffineSource::Qform => "qform",
            AffineSource::Pixdim => "pixdim",
        };
        return Err(format!(
            "the voxel-to-world affine (from the {what}) is singular or not finite (pixdim {:?}); cannot place the voxels",
            &hdr.pixdim[1..4]
        ));
    }
    Ok((source, affine))
}

/// The voxel data block, checked to be complete.
fn voxel_bytes<'a>(path: &Path, hdr: &NiftiHeader, bytes: &'a [u8]) -> Result<&'a [u8]> {
    let need = hdr
        .dims
        .iter()
        .try_fold(hdr.datatype.size(), |acc, &d| acc.checked_mul(d))
        .filter(|&n| n.checked_add(hdr.vox_offset).is_some())
        .ok_or_else(|| {
            Error::format(
                path,
                format!("image dimensions {:?} are too large", hdr.dims),
            )
        })?;
    let found = bytes.len().saturating_sub(hdr.vox_offset);
    if found < need {
        let [nx, ny, nz] = hdr.dims;
        let after = if hdr.gzipped {
            " after decompression"
        } else {
            ""
        };
        return Err(Error::format(
            path,
            format!(
                "voxel data are truncated: {nx}x{ny}x{nz} {} voxels need {need} bytes from offset {}, \
                 but the file holds {found} bytes there{after}",
                hdr.datatype.name(),
                hdr.vox_offset
            ),
        ));
    }
    Ok(&bytes[hdr.vox_offset..hdr.vox_offset + need])
}

// ---------------------------------------------------------------------------
// Converting voxel values

/// One decoded voxel value before scaling.
#[derive(Clone, Copy)]
enum Sample {
    Int(i64),
    /// A uint64 beyond the int64 range.
    Huge(u64),
    Float(f64),
}

impl Sample {
    fn as_f64(self) -> f64 {
        match self {
            Sample::Int(v) => v as f64,
            Sample::Huge(v) => v as f64,
            Sample::Float(v) => v,
        }
    }
}

/// The integral value of a sample after scaling, or `None`.
#[inline]
fn integral(s: Sample, scale: Option<(f64, f64)>) -> Option<i64> {
    match (s, scale) {
        (Sample::Int(v), None) => Some(v),
        (s, scale) => {
            let x = s.as_f64();
            exact_i64(scale.map_or(x, |(m, b)| x * m + b))
        }
    }
}

/// `x` as an i64 when it is a whole number in range.
#[inline]
fn exact_i64(x: f64) -> Option<i64> {
    // 2^63 is exactly representable; the range is [-2^63, 2^63).
    const LIMIT: f64 = 9_223_372_036_854_775_808.0;
    (x.is_finite() && x.fract() == 0.0 && (-LIMIT..LIMIT).contains(&x)).then_some(x as i64)
}

/// What went wrong while converting voxels.
#[derive(Default)]
struct Tally {
    /// Voxels whose value is not an integral int64 (after scaling).
    non_integral: usize,
    /// The first such voxel: index and value.
    first_non_integral: Option<(usize, f64)>,
    /// Integral values the sink refused, with their voxel counts.
    refused: HashMap<i64, usize>,
}

impl Tally {
    fn merge(mut self, other: Tally) -> Tally {
        self.non_integral += other.non_integral;
        self.first_non_integral = match (self.first_non_integral, other.first_non_integral) {
            (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
            (a, b) => a.or(b),
        };
        for (v, n) in other.refused {
            *self.refused.entry(v).or_default() += n;
        }
        self
    }
}

/// Decodes every voxel with `decode` (one element's bytes), scales it and
/// stores `sink(value)` in `out`, in parallel chunks.
fn convert<T, D, S, const N: usize>(
    data: &[u8],
    out: &mut [T],
    decode: D,
    scale: Option<(f64, f64)>,
    sink: &S,
) -> Tally
where
    T: Send,
    D: Fn([u8; N]) -> Sample + Sync,
    S: Fn(i64) -> Option<T> + Sync,
{
    out.par_chunks_mut(CHUNK_VOXELS)
        .zip(data.par_chunks(CHUNK_VOXELS * N))
        .enumerate()
        .map(|(c, (out, data))| {
            let mut tally = Tally::default();
            for (i, (o, b)) in out.iter_mut().zip(data.chunks_exact(N)).enumerate() {
                let s = decode(b.try_into().unwrap());
                match integral(s, scale) {
                    Some(v) => match sink(v) {
                        Some(t) => *o = t,
                        None => *tally.refused.entry(v).or_default() += 1,
                    },
                    None => {
                        if tally.non_integral == 0 {
                            let x = s.as_f64();
                            tally.first_non_integral =
                                Some((c * CHUNK_VOXELS + i, scale.map_or(x, |(m, b)| x * m + b)));
                        }
                        tally.non_integral += 1;
                    }
                }
            }
            tally
        })
        .reduce(Tally::default, Tally::merge)
}

/// [`convert`] for the header's datatype and byte order.
fn decode_into<T: Send, S: Fn(i64) -> Option<T> + Sync>(
    hdr: &NiftiHeader,
    data: &[u8],
    out: &mut [T],
    sink: &S,
) -> Tally {
    let scale = hdr.scaling();
    let big = hdr.big_endian;
    macro_rules! run {
        ($t:ty, $wrap:expr) => {{
            const N: usize = std::mem::size_of::<$t>();
            let wrap = $wrap;
            if big {
                convert(
                    data,
                    out,
                    |b: [u8; N]| wrap(<$t>::from_be_bytes(b)),
                    scale,
                    sink,
                )
            } else {
                convert(
                    data,
                    out,
                    |b: [u8; N]| wrap(<$t>::from_le_bytes(b)),
                    scale,
                    sink,
                )
            }
        }};
    }
    match hdr.datatype {
        Datatype::Uint8 => run!(u8, |v: u8| Sample::Int(v as i64)),
        Datatype::Int8 => run!(i8, |v: i8| Sample::Int(v as i64)),
        Datatype::Int16 => run!(i16, |v: i16| Sample::Int(v as i64)),
        Datatype::Uint16 => run!(u16, |v: u16| Sample::Int(v as i64)),
        Datatype::Int32 => run!(i32, |v: i32| Sample::Int(v as i64)),
        Datatype::Uint32 => run!(u32, |v: u32| Sample::Int(v as i64)),
        Datatype::Int64 => run!(i64, Sample::Int),
        Datatype::Uint64 => run!(u64, |v: u64| i64::try_from(v)
            .map_or(Sample::Huge(v), Sample::Int)),
        Datatype::Float32 => run!(f32, |v: f32| Sample::Float(v as f64)),
        Datatype::Float64 => run!(f64, Sample::Float),
    }
}

/// File value -> internal label, with a table for small values (a
/// convention lookup is a search; this runs once per voxel).
struct InternalLut {
    convention: LabelConvention,
    table: Vec<u8>,
}

impl InternalLut {
    const SIZE: i64 = 1024;
    const INVALID: u8 = u8::MAX;

    fn new(convention: LabelConvention) -> InternalLut {
        let table = (0..Self::SIZE)
            .map(|v| convention.to_internal(v).unwrap_or(Self::INVALID))
            .collect();
        InternalLut { convention, table }
    }

    #[inline]
    fn get(&self, v: i64) -> Option<u8> {
        if (0..Self::SIZE).contains(&v) {
            let l = self.table[v as usize];
            (l != Self::INVALID).then_some(l)
        } else {
            self.convention.to_internal(v)
        }
    }
}

fn check_integral(path: &Path, hdr: &NiftiHeader, tally: &Tally) -> Result<()> {
    let Some((index, value)) = tally.first_non_integral else {
        return Ok(());
    };
    let [nx, ny, _] = hdr.dims;
    let (i, j, k) = (index % nx, (index / nx) % ny, index / (nx * ny));
    let scaled = match hdr.scaling() {
        Some((m, b)) => format!(" after scaling by scl_slope {m} and scl_inter {b}"),
        None => String::new(),
    };
    let what = if hdr.datatype.is_float() {
        "non-integral or non-finite"
    } else {
        "out-of-range or non-integral"
    };
    Err(Error::format(
        path,
        format!(
            "{} of {} {} voxels hold {what} values{scaled} (e.g. {value} at voxel ({i}, {j}, {k})); \
             a label map needs integer labels (is this an intensity image, or one resampled with interpolation?)",
            tally.non_integral,
            hdr.voxel_count(),
            hdr.datatype.name()
        ),
    ))
}

/// One error listing every file value outside `convention`.
fn check_in_convention(
    path: &Path,
    convention: LabelConvention,
    tally: &Tally,
    labels: &[u8],
) -> Result<()> {
    if tally.refused.is_empty() {
        return Ok(());
    }
    let mut refused: Vec<(i64, usize)> = tally.refused.iter().map(|(&v, &n)| (v, n)).collect();
    refused.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let total: usize = refused.iter().map(|r| r.1).sum();
    let mut listed: Vec<String> = refused
        .iter()
        .take(MAX_LISTED_VALUES)
        .map(|&(v, n)| format!("{v} ({})", voxels(n)))
        .collect();
    if refused.len() > MAX_LISTED_VALUES {
        listed.push(format!(
            "and {} more distinct values",
            refused.len() - MAX_LISTED_VALUES
        ));
    }
    // Every distinct file value, to tell which convention would fit.
    let mut present: Vec<i64> = refused.iter().map(|r| r.0).collect();
    let counts = label_counts(labels);
    present.extend(
        (0..=7u8)
            .filter(|&l| counts[l as usize] > 0)
            .map(|l| convention.from_internal(l)),
    );
    Err(Error::format(
        path,
        format!(
            "{} hold values outside the {} label convention ({}): {}; {}",
            voxels(total),
            convention.name(),
            describe_convention(convention),
            listed.join(", "),
            convention_hint(convention, &present)
        ),
    ))
}

fn voxels(n: usize) -> String {
    if n == 1 {
        "1 voxel".into()
    } else {
        format!("{n} voxels")
    }
}

fn label_counts(labels: &[u8]) -> [usize; 256] {
    let mut c = [0usize; 256];
    for &l in labels {
        c[l as usize] += 1;
    }
    c
}

/// "0 background, 1 LV, 2 RV, ..." in value order.
fn describe_convention(c: LabelConvention) -> String {
    let mut s: Vec<Structure> = Structure::ALL.to_vec();
    s.sort_by_key(|&s| c.value_of(s));
    let parts: Vec<String> = s
        .iter()
        .map(|&s| format!("{} {}", c.value_of(s), s.name()))
        .collect();
    format!("0 background, {}", parts.join(", "))
}

/// Which `--labels` would accept every value present.
fn convention_hint(current: LabelConvention, present: &[i64]) -> String {
    let fits: Vec<&str> = LabelConvention::ALL
        .into_iter()
        .filter(|&c| c != current && present.iter().all(|&v| c.to_internal(v).is_some()))
        .map(|c| c.name())
        .collect();
    if fits.is_empty() {
        "no known convention (`labels` imagechd, mmwhs or mmwhs-raw) holds all of the file's values: \
         is this a label map of the seven whole-heart structures?"
            .into()
    } else {
        let opts: Vec<String> = fits.iter().map(|c| format!("`labels` {c}")).collect();
        format!(
            "the file's values fit {}; pass that option if it is the file's convention",
            opts.join(" or ")
        )
    }
}

// ---------------------------------------------------------------------------
// Writing

/// Writes `map` with its labels converted to `convention`: gzip-compressed
/// when the file name ends in `.gz`. The file appears complete or not at all.
pub fn write_label_map(path: &Path, map: &LabelMap, convention: LabelConvention) -> Result<()> {
    let invalid =
        |reason: String| Error::Invalid(format!("cannot write {}: {reason}", path.display()));
    check_writable(map).map_err(invalid)?;
    let values: [i64; 8] = std::array::from_fn(|l| convention.from_internal(l as u8));
    let datatype = if values.iter().all(|&v| (0..256).contains(&v)) {
        Datatype::Uint8
    } else {
        Datatype::Int16
    };
    let spec = HeaderSpec {
        dims: map.dims,
        affine: &map.affine,
        datatype,
        intent: INTENT_LABEL,
        cal: (0.0, values.iter().copied().max().unwrap_or(0) as f32),
        descrip: format!("chdmesh label map, labels {}", convention.name()),
    };
    let header = encode_header(&spec).map_err(invalid)?;
    write_nifti_file(path, |w| {
        write_label_body(w, &header, map, datatype, &values)
    })
}

/// Writes an int16 intensity image (e.g. Hounsfield units) on the grid
/// `dims` with `affine` (mm), the header written exactly as a label map's
/// (same sform and qform bytes for the same affine), with intent none and
/// `cal_min`/`cal_max` the data's range. Atomic, gzip by the `.gz` name.
pub fn write_i16_image(
    path: &Path,
    dims: [usize; 3],
    affine: &Matrix4<f64>,
    data: &[i16],
    descrip: &str,
) -> Result<()> {
    let invalid =
        |reason: String| Error::Invalid(format!("cannot write {}: {reason}", path.display()));
    check_grid(dims, data.len()).map_err(invalid)?;
    let lo = data.iter().copied().min().unwrap_or(0);
    let hi = data.iter().copied().max().unwrap_or(0);
    let spec = HeaderSpec {
        dims,
        affine,
        datatype: Datatype::Int16,
        intent: 0,
        cal: (lo as f32, hi as f32),
        descrip: descrip.to_string(),
    };
    let header = encode_header(&spec).map_err(invalid)?;
    write_nifti_file(path, |w| {
        w.write_all(&header)?;
        let mut buf = Vec::with_capacity(CHUNK_VOXELS * 2);
        for chunk in data.chunks(CHUNK_VOXELS) {
            buf.clear();
            buf.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
            w.write_all(&buf)?;
        }
        Ok(())
    })
}

/// Writes header and body through `body`, gzip-compressed (fixed level,
/// mtime 0, no name: reproducible bytes) when the name ends in `.gz`.
fn write_nifti_file(
    path: &Path,
    body: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    let gzip = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().to_ascii_lowercase().ends_with(".gz"));
    crate::base::fsutil::write_atomically(path, |file| {
        if gzip {
            let gz = GzBuilder::new().mtime(0).operating_system(255);
            let mut w = gz.write(
                BufWriter::with_capacity(1 << 20, file),
                Compression::new(GZIP_LEVEL),
            );
            body(&mut w)?;
            w.finish()?.flush()
        } else {
            let mut w = BufWriter::with_capacity(1 << 20, file);
            body(&mut w)?;
            w.flush()
        }
    })
}

/// Grid dimensions NIfTI-1 can hold, matching the data's length.
fn check_grid(dims: [usize; 3], len: usize) -> std::result::Result<(), String> {
    let n: usize = dims.iter().product();
    if len != n {
        return Err(format!(
            "the data have {len} voxels but the dimensions {dims:?} need {n}"
        ));
    }
    if let Some(&d) = dims.iter().find(|&&d| d == 0 || d > i16::MAX as usize) {
        return Err(format!(
            "dimension {d} cannot be stored in NIfTI-1 (1 to {})",
            i16::MAX
        ));
    }
    Ok(())
}

fn check_writable(map: &LabelMap) -> std::result::Result<(), String> {
    check_grid(map.dims, map.data.len())?;
    if let Some(l) = map.data.iter().find(|&&l| l > 7) {
        return Err(format!(
            "the map holds label {l}, which is not an internal label (0 to 7)"
        ));
    }
    Ok(())
}

fn write_label_body(
    w: &mut dyn Write,
    header: &[u8],
    map: &LabelMap,
    datatype: Datatype,
    values: &[i64; 8],
) -> io::Result<()> {
    w.write_all(header)?;
    let mut buf = Vec::with_capacity(CHUNK_VOXELS * 2);
    for chunk in map.data.chunks(CHUNK_VOXELS) {
        buf.clear();
        match datatype {
            Datatype::Uint8 => buf.extend(chunk.iter().map(|&l| values[l as usize] as u8)),
            _ => buf.extend(
                chunk
                    .iter()
                    .flat_map(|&l| (values[l as usize] as i16).to_le_bytes()),
            ),
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// What a written header says besides the fixed fields.
struct HeaderSpec<'a> {
    dims: [usize; 3],
    affine: &'a Matrix4<f64>,
    datatype: Datatype,
    intent: i16,
    /// `cal_min`, `cal_max`: the display range.
    cal: (f32, f32),
    descrip: String,
}

/// The 352-byte little-endian header (348 + an empty extension flag).
fn encode_header(spec: &HeaderSpec) -> std::result::Result<Vec<u8>, String> {
    let HeaderSpec {
        dims,
        affine,
        datatype,
        ..
    } = *spec;
    let q = qform_of(affine)?;
    let mut h = vec![0u8; SINGLE_VOX_OFFSET];
    let mut put = |at: usize, b: &[u8]| h[at..at + b.len()].copy_from_slice(b);
    put(0, &(HEADER_SIZE as i32).to_le_bytes());
    put(38, b"r");
    let dim = [
        3,
        dims[0] as i16,
        dims[1] as i16,
        dims[2] as i16,
        1,
        1,
        1,
        1,
    ];
    for (i, d) in dim.iter().enumerate() {
        put(40 + 2 * i, &d.to_le_bytes());
    }
    put(68, &spec.intent.to_le_bytes());
    put(70, &datatype.code().to_le_bytes());
    put(72, &(8 * datatype.size() as i16).to_le_bytes());
    let pixdim = [
        q.qfac, q.zooms[0], q.zooms[1], q.zooms[2], 1.0, 1.0, 1.0, 1.0,
    ];
    for (i, p) in pixdim.iter().enumerate() {
        put(76 + 4 * i, &(*p as f32).to_le_bytes());
    }
    put(108, &(SINGLE_VOX_OFFSET as f32).to_le_bytes());
    put(112, &1.0f32.to_le_bytes()); // scl_slope: values are stored as is
    put(123, &[2]); // xyzt_units: mm, time unknown
    put(124, &spec.cal.1.to_le_bytes()); // cal_max
    put(128, &spec.cal.0.to_le_bytes()); // cal_min
    let descrip = spec.descrip.as_bytes();
    put(148, &descrip[..descrip.len().min(79)]);
    put(252, &1i16.to_le_bytes()); // qform_code: scanner
    put(254, &1i16.to_le_bytes()); // sform_code: scanner
    for (i, v) in q.bcd.iter().chain(&q.offset).enumerate() {
        put(256 + 4 * i, &(*v as f32).to_le_bytes());
    }
    for r in 0..3 {
        for c in 0..4 {
            put(280 + 16 * r + 4 * c, &(affine[(r, c)] as f32).to_le_bytes());
        }
    }
    put(344, b"n+1\0");
    Ok(h)
}

/// qform parameters of an affine.
struct Qform {
    bcd: [f64; 3],
    offset: [f64; 3],
    qfac: f64,
    zooms: [f64; 3],
}

/// nibabel's `set_qform`: zooms are the column norms; a left-handed
/// rotation gets `qfac = -1` with its last column negated; shears are
/// dropped by taking the rotation of the polar decomposition.
fn qform_of(affine: &Matrix4<f64>) -> std::result::Result<Qform, String> {
    if affine.iter().any(|x| !x.is_finite()) {
        return Err("the affine holds non-finite values".into());
    }
    let lin: Matrix3<f64> = affine.fixed_view::<3, 3>(0, 0).into();
    let zooms: [f64; 3] = std::array::from_fn(|c| lin.column(c).norm());
    if lin.determinant() == 0.0 || zooms.contains(&0.0) {
        return Err(format!(
            "the affine's linear part is singular (column norms {zooms:?})"
        ));
    }
    let mut r = lin;
    for (c, z) in zooms.iter().enumerate() {
        r.column_mut(c).scale_mut(1.0 / z);
    }
    let qfac = if r.determinant() > 0.0 { 1.0 } else { -1.0 };
    if qfac < 0.0 {
        r.column_mut(2).neg_mut();
    }
    let svd = r.svd(true, true);
    let rotation = svd.u.unwrap() * svd.v_t.unwrap();
    let [_, b, c, d] = rotation_to_quaternion(&rotation);
    Ok(Qform {
        bcd: [b, c, d],
        offset: [affine[(0, 3)], affine[(1, 3)], affine[(2, 3)]],
        qfac,
        zooms,
    })
}

/// Unit quaternion (a, b, c, d) with a >= 0 of a proper rotation
/// (Shepperd's method: divide by the largest diagonal term for accuracy).
fn rotation_to_quaternion(m: &Matrix3<f64>) -> [f64; 4] {
    let t = m.trace();
    let q = if t > 0.0 {
        let s = 2.0 * (t + 1.0).sqrt();
        [
            s / 4.0,
            (m[(2, 1)] - m[(1, 2)]) / s,
            (m[(0, 2)] - m[(2, 0)]) / s,
            (m[(1, 0)] - m[(0, 1)]) / s,
        ]
    } else if m[(0, 0)] > m[(1, 1)] && m[(0, 0)] > m[(2, 2)] {
        let s = 2.0 * (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).sqrt();
        [
            (m[(2, 1)] - m[(1, 2)]) / s,
            s / 4.0,
            (m[(0, 1)] + m[(1, 0)]) / s,
            (m[(0, 2)] + m[(2, 0)]) / s,
        ]
    } else if m[(1, 1)] > m[(2, 2)] {
        let s = 2.0 * (1.0 + m[(1, 1)] - m[(0, 0)] - m[(2, 2)]).sqrt();
        [
            (m[(0, 2)] - m[(2, 0)]) / s,
            (m[(0, 1)] + m[(1, 0)]) / s,
            s / 4.0,
            (m[(1, 2)] + m[(2, 1)]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + m[(2, 2)] - m[(0, 0)] - m[(1, 1)]).sqrt();
        [
            (m[(1, 0)] - m[(0, 1)]) / s,
            (m[(0, 2)] + m[(2, 0)]) / s,
            (m[(1, 2)] + m[(2, 1)]) / s,
            s / 4.0,
        ]
    };
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|x| sign * x / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trips_through_rotation() {
        let angle: f64 = 0.7;
        let axis = nalgebra::Vector3::new(1.0, -2.0, 0.5).normalize();
        let rot = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        let q = rotation_to_quaternion(rot.matrix());
        assert!(q[0] >= 0.0);
        let back = quaternion_to_rotation(quaternion_a(q[1], q[2], q[3]), q[1], q[2], q[3]);
        assert!((back - rot.matrix()).abs().max() < 1e-12);
        // 180 degrees about y: a = 0.
        let flip = Matrix3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0);
        let q = rotation_to_quaternion(&flip);
        assert!(q[0].abs() < 1e-12 && (q[2] - 1.0).abs() < 1e-12, "{q:?}");
    }

    #[test]
    fn exact_integers_only() {
        assert_eq!(exact_i64(3.0), Some(3));
        assert_eq!(exact_i64(-0.0), Some(0));
        assert_eq!(exact_i64(0.5), None);
        assert_eq!(exact_i64(f64::NAN), None);
        assert_eq!(exact_i64(9.3e18), None);
    }
}
