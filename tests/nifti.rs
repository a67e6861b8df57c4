//! NIfTI-1 reading/writing and nearest-neighbour resampling: round trips,
//! hand-crafted files for every datatype and failure, and the real map.

use std::fs;
use std::path::Path;

use crate::util::*;

use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::labelmap::nifti::{self, AffineSource, Datatype};
use chdmesh::labelmap::{resample, LabelMap};
use nalgebra::{Matrix3, Matrix4, Vector4};

// ---------------------------------------------------------------------------
// Helpers

/// Asserts that `r` failed with a message naming the file and every needle.
#[track_caller]
fn assert_fails<T: std::fmt::Debug>(
    r: chdmesh::Result<T>,
    path: &Path,
    needles: &[&str],
) -> String {
    let msg = r.expect_err("expected an error").to_string();
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(
        msg.contains(name.as_ref()),
        "message does not name {name}: {msg}"
    );
    for n in needles {
        assert!(msg.contains(n), "message lacks {n:?}: {msg}");
    }
    msg
}

fn approx(a: &Matrix4<f64>, b: &Matrix4<f64>, tol: f64) -> bool {
    (a - b).abs().max() <= tol
}

/// A small map holding every label, with an f32-exact permuted and flipped
/// affine (i -> -z, j -> +x, k -> +y), so reading gives back the same bits.
fn sample_map() -> LabelMap {
    let dims = [5, 4, 3];
    let affine = Matrix4::new(
        0.0, 0.5, 0.0, 10.5, //
        0.0, 0.0, 0.75, -20.25, //
        -1.25, 0.0, 0.0, 30.0, //
        0.0, 0.0, 0.0, 1.0,
    );
    let mut map = LabelMap::new(dims, affine);
    for (n, v) in map.data.iter_mut().enumerate() {
        *v = ((n * 7 + n / 5) % 8) as u8;
    }
    map
}

fn rotation(axis: [f64; 3], angle: f64) -> Matrix3<f64> {
    let axis = nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis));
    *nalgebra::Rotation3::from_axis_angle(&axis, angle).matrix()
}

fn affine_from(lin: Matrix3<f64>, offset: [f64; 3]) -> Matrix4<f64> {
    let mut a = Matrix4::identity();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&lin);
    for r in 0..3 {
        a[(r, 3)] = offset[r];
    }
    a
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

// ---------------------------------------------------------------------------
// Datatypes and byte orders

#[test]
fn every_integer_datatype_in_both_byte_orders() {
    let dir = tempdir();
    for code in INT_CODES {
        for big in [false, true] {
            let raw = RawNifti::new(DIMS, code, encode(code, &labels_f64(), big), big);
            let path = raw.write(dir.path(), &format!("dt{code}-{big}.nii"));
            let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
            assert_eq!(map.dims, [3, 2, 2]);
            assert_eq!(map.data, LABELS, "datatype {code}, big-endian {big}");
            let hdr = nifti::read_header(&path).unwrap();
            assert_eq!(hdr.datatype.code(), code);
            assert_eq!(hdr.big_endian, big);
        }
    }
}

#[test]
fn raw_values_keep_sign_and_magnitude() {
    let dir = tempdir();
    let cases: [(i16, f64); 8] = [
        (2, 255.0),
        (256, -128.0),
        (4, -32768.0),
        (512, 65535.0),
        (8, -2_000_000_000.0),
        (768, 4_000_000_000.0),
        (1024, -((1u64 << 40) as f64)),
        (1280, (1u64 << 40) as f64),
    ];
    for (code, extreme) in cases {
        for big in [false, true] {
            let values = [0.0, 1.0, extreme, 3.0];
            let raw = RawNifti::new([2, 2, 1], code, encode(code, &values, big), big);
            let path = raw.write(dir.path(), &format!("raw{code}-{big}.nii"));
            let (hdr, got) = nifti::read_values(&path).unwrap();
            assert_eq!(hdr.dims, [2, 2, 1]);
            assert_eq!(
                got,
                values.map(|v| v as i64),
                "datatype {code}, big-endian {big}"
            );
        }
    }
    // A uint64 beyond int64 cannot be a label value.
    let raw = RawNifti::new([1, 1, 1], 1280, u64::MAX.to_le_bytes().to_vec(), false);
    let path = raw.write(dir.path(), "huge.nii");
    assert_fails(
        nifti::read_values(&path),
        &path,
        &["out-of-range", "uint64"],
    );
}

#[test]
fn floats_with_integral_values_are_accepted() {
    let dir = tempdir();
    for code in [16, 64] {
        for big in [false, true] {
            let mut values = labels_f64();
            values[0] = -0.0;
            let raw = RawNifti::new(DIMS, code, encode(code, &values, big), big);
            let path = raw.write(dir.path(), &format!("float{code}-{big}.nii"));
            let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
            assert_eq!(map.data, LABELS, "datatype {code}, big-endian {big}");
        }
    }
}

#[test]
fn floats_with_fractional_or_nan_values_are_rejected() {
    let dir = tempdir();
    for code in [16, 64] {
        for big in [false, true] {
            let mut values = labels_f64();
            values[4] = 0.5; // voxel (1, 1, 0)
            let raw = RawNifti::new(DIMS, code, encode(code, &values, big), big);
            let path = raw.write(dir.path(), &format!("half{code}-{big}.nii"));
            assert_fails(
                nifti::read_label_map(&path, LabelConvention::ImageChd),
                &path,
                &[
                    "non-integral",
                    "0.5",
                    "(1, 1, 0)",
                    if code == 16 { "float32" } else { "float64" },
                ],
            );
            values[4] = f64::NAN;
            let raw = RawNifti::new(DIMS, code, encode(code, &values, big), big);
            let path = raw.write(dir.path(), &format!("nan{code}-{big}.nii"));
            assert_fails(
                nifti::read_label_map(&path, LabelConvention::ImageChd),
                &path,
                &["NaN"],
            );
        }
    }
}

#[test]
fn scl_slope_and_inter_are_applied() {
    let dir = tempdir();
    // int16 stored 0..3 with slope 2, inter 1 -> 1, 3, 5, 7.
    let mut raw = RawNifti::new([4, 1, 1], 4, encode(4, &[0.0, 1.0, 2.0, 3.0], false), false);
    raw.scl = (2.0, 1.0);
    let path = raw.write(dir.path(), "scaled.nii");
    assert_eq!(
        nifti::read_label_map(&path, LabelConvention::ImageChd)
            .unwrap()
            .data,
        [1, 3, 5, 7]
    );
    // float32 2, 4, 6 with slope 0.5 -> 1, 2, 3.
    let mut raw = RawNifti::new([3, 1, 1], 16, encode(16, &[2.0, 4.0, 6.0], true), true);
    raw.scl = (0.5, 0.0);
    let path = raw.write(dir.path(), "scaled-float.nii");
    assert_eq!(
        nifti::read_label_map(&path, LabelConvention::ImageChd)
            .unwrap()
            .data,
        [1, 2, 3]
    );
    // Slope 0 or NaN means unscaled (as nibabel).
    for slope in [0.0, f32::NAN] {
        let mut raw = RawNifti::new([2, 1, 1], 2, vec![5, 6], false);
        raw.scl = (slope, 3.0);
        let path = raw.write(dir.path(), "unscaled.nii");
        assert_eq!(
            nifti::read_label_map(&path, LabelConvention::ImageChd)
                .unwrap()
                .data,
            [5, 6]
        );
    }
    // A scaled value that is not integral.
    let mut raw = RawNifti::new([2, 1, 1], 2, vec![2, 3], false);
    raw.scl = (0.5, 0.0);
    let path = raw.write(dir.path(), "half-scaled.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["scl_slope 0.5", "1.5"],
    );
    // A valid slope with an infinite intercept is a broken header.
    let mut raw = RawNifti::new([2, 1, 1], 2, vec![2, 3], false);
    raw.scl = (1.0, f32::INFINITY);
    let path = raw.write(dir.path(), "inf-inter.nii");
    assert_fails(nifti::read_header(&path), &path, &["scl_inter"]);
}

#[test]
fn complex_rgb_binary_and_unknown_datatypes_are_rejected_by_name() {
    let dir = tempdir();
    for (code, name) in [
        (32, "complex64"),
        (1792, "complex128"),
        (2048, "complex256"),
        (128, "RGB24"),
        (2304, "RGBA32"),
        (1, "binary"),
        (1536, "float128"),
        (999, "unknown datatype code 999"),
    ] {
        for big in [false, true] {
            let raw = RawNifti::new([2, 2, 2], code, vec![0; 8 * 32], big);
            let path = raw.write(dir.path(), &format!("dt{code}.nii"));
            assert_fails(
                nifti::read_label_map(&path, LabelConvention::ImageChd),
                &path,
                &[name],
            );
            assert_fails(nifti::read_header(&path), &path, &[name]);
        }
    }
}

// ---------------------------------------------------------------------------
// Dimensions

#[test]
fn four_d_series_are_rejected_but_singleton_dims_accepted() {
    let dir = tempdir();
    let data = vec![1u8; 16];
    let with_dim = |dim: [i16; 8]| {
        let mut raw = RawNifti::new([2, 2, 2], 2, data.clone(), false);
        raw.dim = dim;
        raw
    };
    let path = with_dim([4, 2, 2, 2, 2, 1, 1, 1]).write(dir.path(), "series.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["4-D with 2 volumes"],
    );
    for (name, dim) in [
        ("t1.nii", [4, 2, 2, 2, 1, 1, 1, 1]),
        ("t1c1.nii", [5, 2, 2, 2, 1, 1, 1, 1]),
        // Entries beyond dim[0] are ignored.
        ("stale.nii", [3, 2, 2, 2, 7, 0, 0, 0]),
    ] {
        let path = with_dim(dim).write(dir.path(), name);
        let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
        assert_eq!((map.dims, map.data.len()), ([2, 2, 2], 8), "{name}");
    }
    let path = with_dim([5, 2, 2, 2, 1, 3, 1, 1]).write(dir.path(), "5d.nii");
    assert_fails(nifti::read_header(&path), &path, &["dim[5] = 3"]);
    let path = with_dim([2, 4, 4, 1, 1, 1, 1, 1]).write(dir.path(), "2d.nii");
    assert_fails(nifti::read_header(&path), &path, &["2-D", "must be 3-D"]);
    let path = with_dim([3, 2, 0, 2, 1, 1, 1, 1]).write(dir.path(), "zero.nii");
    assert_fails(nifti::read_header(&path), &path, &["dim[2] = 0"]);
    let path = with_dim([9, 2, 2, 2, 1, 1, 1, 1]).write(dir.path(), "dim0.nii");
    assert_fails(nifti::read_header(&path), &path, &["dim[0] = 9"]);
}

// ---------------------------------------------------------------------------
// Damaged and foreign files

#[test]
fn empty_short_and_foreign_files_are_rejected() {
    let dir = tempdir();
    let empty = dir.path().join("empty.nii");
    fs::write(&empty, b"").unwrap();
    assert_fails(
        nifti::read_label_map(&empty, LabelConvention::ImageChd),
        &empty,
        &["empty"],
    );
    assert_fails(nifti::read_header(&empty), &empty, &["empty"]);

    let short = dir.path().join("short.nii");
    fs::write(&short, [0u8; 100]).unwrap();
    assert_fails(
        nifti::read_label_map(&short, LabelConvention::ImageChd),
        &short,
        &["too short", "100 bytes"],
    );

    let good = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    let mut raw = good.clone();
    raw.magic = *b"abc\0";
    let path = raw.write(dir.path(), "magic.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["wrong magic", "abc"],
    );
    raw.magic = *b"ni1\0";
    let path = raw.write(dir.path(), "pair.hdr");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["two-file", "ni1"],
    );

    let mut raw = good.clone();
    raw.sizeof_hdr = 540;
    let path = raw.write(dir.path(), "nifti2.nii");
    assert_fails(nifti::read_header(&path), &path, &["NIfTI-2"]);
    raw.sizeof_hdr = 12345;
    let path = raw.write(dir.path(), "garbage.nii");
    assert_fails(nifti::read_header(&path), &path, &["sizeof_hdr is 12345"]);

    let missing = dir.path().join("missing.nii");
    assert_fails(
        nifti::read_label_map(&missing, LabelConvention::ImageChd),
        &missing,
        &["No such file"],
    );
}

#[test]
fn short_data_are_reported_with_expected_and_found_bytes() {
    let dir = tempdir();
    let mut raw = RawNifti::new(DIMS, 4, encode(4, &labels_f64(), false), false);
    raw.data.truncate(20); // 24 bytes needed
    let path = raw.write(dir.path(), "short-data.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["truncated", "need 24 bytes", "holds 20 bytes"],
    );
    // The header alone is fine: read_header does not read the data.
    assert_eq!(nifti::read_header(&path).unwrap().data_bytes(), 24);
    let gz = dir.path().join("short-data.nii.gz");
    fs::write(&gz, gzip(&raw.bytes())).unwrap();
    assert_fails(
        nifti::read_values(&gz),
        &gz,
        &["need 24 bytes", "after decompression"],
    );
}

#[test]
fn truncated_and_corrupt_gzip_are_reported() {
    let dir = tempdir();
    let values: Vec<f64> = (0..4096).map(|n| ((n * 31 + n / 7) % 8) as f64).collect();
    let raw = RawNifti::new([16, 16, 16], 4, encode(4, &values, false), false);
    let gz = gzip(&raw.bytes());
    let cut = dir.path().join("cut.nii.gz");
    fs::write(&cut, &gz[..gz.len() / 2]).unwrap();
    assert_fails(
        nifti::read_label_map(&cut, LabelConvention::ImageChd),
        &cut,
        &["gzip", "truncated or corrupt"],
    );
    // Cut just before the CRC/size trailer.
    let cut = dir.path().join("no-trailer.nii.gz");
    fs::write(&cut, &gz[..gz.len() - 6]).unwrap();
    assert_fails(
        nifti::read_label_map(&cut, LabelConvention::ImageChd),
        &cut,
        &["truncated or corrupt"],
    );
    // Damaged CRC.
    let mut bad = gz.clone();
    let n = bad.len();
    bad[n - 8] ^= 0xff;
    let path = dir.path().join("crc.nii.gz");
    fs::write(&path, &bad).unwrap();
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["truncated or corrupt"],
    );
    // Only the gzip magic.
    let path = dir.path().join("magic-only.nii.gz");
    fs::write(&path, [0x1f, 0x8b]).unwrap();
    assert_fails(nifti::read_header(&path), &path, &["truncated or corrupt"]);
}

#[test]
fn vox_offset_is_checked_and_extensions_skipped() {
    let dir = tempdir();
    let good = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    // Data after a 16-byte extension block.
    let mut raw = good.clone();
    raw.vox_offset = 368.0;
    raw.gap = vec![0xab; 20];
    let path = raw.write(dir.path(), "ext.nii");
    assert_eq!(
        nifti::read_label_map(&path, LabelConvention::ImageChd)
            .unwrap()
            .data,
        LABELS
    );
    // 0: unset, data follow the header.
    let mut raw = good.clone();
    raw.vox_offset = 0.0;
    let path = raw.write(dir.path(), "zero-offset.nii");
    assert_eq!(
        nifti::read_label_map(&path, LabelConvention::ImageChd)
            .unwrap()
            .data,
        LABELS
    );
    for (name, off, needle) in [
        ("low.nii", 100.0, "inside the header"),
        ("frac.nii", 352.5, "whole number"),
    ] {
        let mut raw = good.clone();
        raw.vox_offset = off;
        let path = raw.write(dir.path(), name);
        assert_fails(nifti::read_header(&path), &path, &["vox_offset", needle]);
    }
}

#[test]
fn gzip_is_detected_by_content_not_name() {
    let dir = tempdir();
    let raw = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    let gz_named_nii = dir.path().join("really-gz.nii");
    fs::write(&gz_named_nii, gzip(&raw.bytes())).unwrap();
    let plain_named_gz = dir.path().join("really-plain.nii.gz");
    fs::write(&plain_named_gz, raw.bytes()).unwrap();
    for path in [&gz_named_nii, &plain_named_gz] {
        assert_eq!(
            nifti::read_label_map(path, LabelConvention::ImageChd)
                .unwrap()
                .data,
            LABELS
        );
    }
    assert!(nifti::read_header(&gz_named_nii).unwrap().gzipped);
    assert!(!nifti::read_header(&plain_named_gz).unwrap().gzipped);
}

// ---------------------------------------------------------------------------
// Label conventions

#[test]
fn values_outside_the_convention_are_listed_once() {
    let dir = tempdir();
    // 9 and 12 are no ImageCHD label.
    let raw = RawNifti::new([3, 2, 1], 2, vec![0, 9, 1, 9, 12, 7], false);
    let path = raw.write(dir.path(), "nine.nii");
    let msg = assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &[
            "3 voxels",
            "imagechd",
            "9 (2 voxels)",
            "12 (1 voxel)",
            "`labels`",
        ],
    );
    assert!(
        msg.find("9 (2").unwrap() < msg.find("12 (1 voxel)").unwrap(),
        "most frequent first: {msg}"
    );

    // 3 is not a raw MMWHS intensity, but fits the small conventions.
    let raw = RawNifti::new([3, 1, 1], 4, encode(4, &[0.0, 3.0, 1.0], false), false);
    let path = raw.write(dir.path(), "three.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::MmwhsRaw),
        &path,
        &[
            "mmwhs-raw",
            "205 Myo",
            "3 (1 voxel)",
            "1 (1 voxel)",
            "`labels` imagechd or `labels` mmwhs",
        ],
    );

    // Raw intensities read as ImageCHD: the hint names mmwhs-raw.
    let raw = RawNifti::new([3, 1, 1], 4, encode(4, &[0.0, 205.0, 850.0], false), false);
    let path = raw.write(dir.path(), "raw.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["`labels` mmwhs-raw"],
    );

    // An intensity image: many values, no convention fits.
    let values: Vec<f64> = (0..64).map(|n| (n * 37 % 1000) as f64 - 200.0).collect();
    let raw = RawNifti::new([4, 4, 4], 4, encode(4, &values, false), false);
    let path = raw.write(dir.path(), "ct.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::Mmwhs),
        &path,
        &["more distinct values", "no known convention"],
    );
}

#[test]
fn reading_and_writing_with_different_conventions_relabels() {
    let dir = tempdir();
    let map = sample_map();
    let raw_path = dir.path().join("raw.nii.gz");
    nifti::write_label_map(&raw_path, &map, LabelConvention::MmwhsRaw).unwrap();
    let read = nifti::read_label_map(&raw_path, LabelConvention::MmwhsRaw).unwrap();
    let chd_path = dir.path().join("chd.nii");
    nifti::write_label_map(&chd_path, &read, LabelConvention::ImageChd).unwrap();
    let (_, values) = nifti::read_values(&chd_path).unwrap();
    assert_eq!(
        values,
        map.data.iter().map(|&l| l as i64).collect::<Vec<_>>()
    );
    let (hdr, raw_values) = nifti::read_values(&raw_path).unwrap();
    assert_eq!(hdr.datatype, Datatype::Int16);
    let lv = map
        .data
        .iter()
        .position(|&l| l == Structure::LV.label())
        .unwrap();
    assert_eq!(raw_values[lv], 500);
}

// ---------------------------------------------------------------------------
// Affines

fn oriented(sform_code: i16, qform_code: i16) -> RawNifti {
    let mut raw = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    raw.pixdim = [1.0, 2.0, 3.0, 4.0, 1.0, 1.0, 1.0, 1.0];
    raw.sform_code = sform_code;
    raw.qform_code = qform_code;
    raw.srow = [
        [0.0, 3.0, 0.0, -5.0],
        [2.0, 0.0, 0.0, 6.0],
        [0.0, 0.0, -4.0, 7.0],
    ];
    // 90 degrees about z.
    raw.quatern = [0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2];
    raw.qoffset = [1.0, 2.0, 3.0];
    raw
}

#[test]
fn sform_beats_qform_beats_pixdim() {
    let dir = tempdir();
    let sform = Matrix4::new(
        0.0, 3.0, 0.0, -5.0, 2.0, 0.0, 0.0, 6.0, 0.0, 0.0, -4.0, 7.0, 0.0, 0.0, 0.0, 1.0,
    );
    let qform = Matrix4::new(
        0.0, -3.0, 0.0, 1.0, 2.0, 0.0, 0.0, 2.0, 0.0, 0.0, 4.0, 3.0, 0.0, 0.0, 0.0, 1.0,
    );
    let pixdim = Matrix4::from_diagonal(&Vector4::new(2.0, 3.0, 4.0, 1.0));
    for (name, s, q, source, expected) in [
        ("both.nii", 1, 1, AffineSource::Sform, sform),
        ("aligned.nii", 2, 1, AffineSource::Sform, sform),
        ("qonly.nii", 0, 1, AffineSource::Qform, qform),
        ("none.nii", 0, 0, AffineSource::Pixdim, pixdim),
    ] {
        let path = oriented(s, q).write(dir.path(), name);
        let hdr = nifti::read_header(&path).unwrap();
        assert_eq!(hdr.affine_source, source, "{name}");
        assert!(
            approx(&hdr.affine, &expected, 1e-6),
            "{name}: {}",
            hdr.affine
        );
        let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
        assert!(approx(&map.affine, &expected, 1e-6), "{name}");
    }
}

#[test]
fn qfac_minus_one_flips_k_like_the_real_file() {
    let dir = tempdir();
    let mut raw = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    raw.qform_code = 1;
    raw.quatern = [0.0, 1.0, 0.0];
    raw.qoffset = [112.1, -124.5116, -179.875];
    raw.pixdim = [-1.0, 0.488281, 0.488281, 0.625, 0.0, 0.0, 0.0, 0.0];
    let path = raw.write(dir.path(), "qfac.nii");
    let expected = Matrix4::new(
        -0.488281, 0.0, 0.0, 112.1, 0.0, 0.488281, 0.0, -124.5116, 0.0, 0.0, 0.625, -179.875, 0.0,
        0.0, 0.0, 1.0,
    );
    let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
    assert!(approx(&map.affine, &expected, 1e-5), "{}", map.affine);
    // qfac 0 is read as 1: k is not flipped.
    raw.pixdim[0] = 0.0;
    let path = raw.write(dir.path(), "qfac0.nii");
    let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
    assert!((map.affine[(2, 2)] + 0.625).abs() < 1e-6, "{}", map.affine);
    // A qform with a negative voxel size is refused (as nibabel does).
    raw.pixdim[2] = -0.5;
    let path = raw.write(dir.path(), "negative.nii");
    assert_fails(nifti::read_header(&path), &path, &["pixdim[2]", "negative"]);
}

#[test]
fn singular_affines_are_rejected() {
    let dir = tempdir();
    let mut raw = oriented(1, 0);
    raw.srow[2] = [0.0; 4];
    let path = raw.write(dir.path(), "flat.nii");
    assert_fails(nifti::read_header(&path), &path, &["singular", "sform"]);
    let mut raw = oriented(0, 0);
    raw.pixdim[3] = 0.0;
    let path = raw.write(dir.path(), "zero-pixdim.nii");
    assert_fails(
        nifti::read_label_map(&path, LabelConvention::ImageChd),
        &path,
        &["singular"],
    );
}

#[test]
fn spatial_units_are_converted_to_mm() {
    let dir = tempdir();
    let mut raw = RawNifti::new(DIMS, 2, LABELS.to_vec(), false);
    raw.pixdim = [1.0, 0.001, 0.002, 0.0005, 0.0, 0.0, 0.0, 0.0];
    raw.xyzt_units = 1 | 8; // metres, seconds
    let path = raw.write(dir.path(), "metres.nii");
    let hdr = nifti::read_header(&path).unwrap();
    assert!(
        (hdr.affine[(0, 0)] - 0.001).abs() < 1e-9,
        "header affine stays in file units"
    );
    let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
    let s = map.spacing();
    assert!(
        (s[0] - 1.0).abs() < 1e-6 && (s[1] - 2.0).abs() < 1e-6 && (s[2] - 0.5).abs() < 1e-6,
        "{s:?}"
    );
}

// ---------------------------------------------------------------------------
// Writing

#[test]
fn round_trips_in_every_convention_plain_and_gzip() {
    let dir = tempdir();
    let map = sample_map();
    for convention in LabelConvention::ALL {
        for ext in ["nii", "nii.gz"] {
            let path = dir.path().join(format!("map-{convention}.{ext}"));
            nifti::write_label_map(&path, &map, convention).unwrap();
            let bytes = fs::read(&path).unwrap();
            assert_eq!(
                bytes.starts_with(&[0x1f, 0x8b]),
                ext == "nii.gz",
                "{}",
                path.display()
            );

            let back = nifti::read_label_map(&path, convention).unwrap();
            assert_eq!(back, map, "{}", path.display());

            let hdr = nifti::read_header(&path).unwrap();
            let expected_type = if convention == LabelConvention::MmwhsRaw {
                Datatype::Int16
            } else {
                Datatype::Uint8
            };
            assert_eq!(hdr.datatype, expected_type);
            assert_eq!((hdr.sform_code, hdr.qform_code, hdr.xyzt_units), (1, 1, 2));
            assert_eq!(hdr.vox_offset, 352);
            assert!(!hdr.big_endian);
            assert!(
                approx(&hdr.qform_affine(), &hdr.sform_affine(), 1e-6),
                "qform agrees with sform"
            );
            let (_, values) = nifti::read_values(&path).unwrap();
            let expected: Vec<i64> = map
                .data
                .iter()
                .map(|&l| convention.from_internal(l))
                .collect();
            assert_eq!(values, expected);

            // Writing the same map again, or what was read, gives the same bytes.
            let again = dir.path().join(format!("again-{convention}.{ext}"));
            nifti::write_label_map(&again, &back, convention).unwrap();
            assert_eq!(fs::read(&again).unwrap(), bytes, "{}", again.display());
        }
    }
}

#[test]
fn rewriting_what_was_read_is_byte_identical() {
    // An affine that is not f32-exact: the first write rounds it, and from
    // then on read -> write is a fixed point.
    let dir = tempdir();
    let mut map = sample_map();
    map.affine = affine_from(
        rotation([1.0, 2.0, -0.5], 0.9) * Matrix3::from_diagonal(&[0.7, 1.1, 0.3].into()),
        [-3.3, 17.77, 101.01],
    );
    let p1 = dir.path().join("a.nii.gz");
    nifti::write_label_map(&p1, &map, LabelConvention::Mmwhs).unwrap();
    let m1 = nifti::read_label_map(&p1, LabelConvention::Mmwhs).unwrap();
    assert!(approx(&m1.affine, &map.affine, 1e-5));
    assert_eq!(m1.data, map.data);
    let p2 = dir.path().join("b.nii.gz");
    nifti::write_label_map(&p2, &m1, LabelConvention::Mmwhs).unwrap();
    let m2 = nifti::read_label_map(&p2, LabelConvention::Mmwhs).unwrap();
    let p3 = dir.path().join("c.nii.gz");
    nifti::write_label_map(&p3, &m2, LabelConvention::Mmwhs).unwrap();
    assert_eq!(m1, m2);
    assert_eq!(fs::read(&p2).unwrap(), fs::read(&p3).unwrap());
    // Two writes of one map are identical too.
    let p4 = dir.path().join("d.nii.gz");
    nifti::write_label_map(&p4, &map, LabelConvention::Mmwhs).unwrap();
    assert_eq!(fs::read(&p1).unwrap(), fs::read(&p4).unwrap());
}

#[test]
fn qform_of_left_handed_and_sheared_affines() {
    let dir = tempdir();
    let mut map = sample_map();
    // Left-handed: a rotation with one axis flipped.
    let lin = rotation([0.3, -1.0, 0.2], 1.1) * Matrix3::from_diagonal(&[0.8, -1.5, 0.6].into());
    map.affine = affine_from(lin, [4.0, 5.0, -6.0]);
    let path = dir.path().join("left.nii");
    nifti::write_label_map(&path, &map, LabelConvention::ImageChd).unwrap();
    let hdr = nifti::read_header(&path).unwrap();
    assert_eq!(hdr.pixdim[0], -1.0);
    assert!(
        approx(&hdr.qform_affine(), &map.affine, 1e-5),
        "{}\n{}",
        hdr.qform_affine(),
        map.affine
    );

    // Sheared: the sform keeps the shear, the qform is rotation x zooms.
    let shear = Matrix3::new(1.0, 0.3, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    let lin =
        rotation([1.0, 1.0, 1.0], 0.5) * shear * Matrix3::from_diagonal(&[0.5, 0.5, 2.0].into());
    map.affine = affine_from(lin, [1.0, 2.0, 3.0]);
    let path = dir.path().join("shear.nii");
    nifti::write_label_map(&path, &map, LabelConvention::ImageChd).unwrap();
    let hdr = nifti::read_header(&path).unwrap();
    assert_eq!(hdr.affine_source, AffineSource::Sform);
    assert!(approx(&hdr.affine, &map.affine, 1e-5));
    let q = hdr.qform_affine();
    let qlin: Matrix3<f64> = q.fixed_view::<3, 3>(0, 0).into();
    for c in 0..3 {
        let norm = qlin.column(c).norm();
        assert!(
            (norm - lin.column(c).norm()).abs() < 1e-5,
            "column {c} keeps its length"
        );
        for d in c + 1..3 {
            assert!(
                qlin.column(c).dot(&qlin.column(d)).abs() < 1e-5,
                "qform columns are orthogonal"
            );
        }
    }
    assert!(qlin.determinant() > 0.0);
    assert!(
        (q.fixed_view::<3, 1>(0, 3) - map.affine.fixed_view::<3, 1>(0, 3))
            .abs()
            .max()
            < 1e-5
    );
}

#[test]
fn failed_writes_leave_existing_files_untouched() {
    let dir = tempdir();
    let path = dir.path().join("keep.nii.gz");
    fs::write(&path, b"old content").unwrap();
    let mut bad = sample_map();
    bad.data.pop();
    let msg = nifti::write_label_map(&path, &bad, LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("keep.nii.gz") && msg.contains("voxels"),
        "{msg}"
    );
    let mut bad = sample_map();
    bad.data[0] = 9;
    let msg = nifti::write_label_map(&path, &bad, LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("label 9"), "{msg}");
    let mut bad = sample_map();
    bad.affine[(0, 1)] = 0.0; // column j becomes zero
    let msg = nifti::write_label_map(&path, &bad, LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("singular"), "{msg}");
    assert_eq!(fs::read(&path).unwrap(), b"old content");

    // An I/O failure (missing directory) names the file.
    let nowhere = dir.path().join("no-such-dir").join("x.nii");
    let msg = nifti::write_label_map(&nowhere, &sample_map(), LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("x.nii"), "{msg}");

    // A successful overwrite replaces the file and leaves no temporary behind.
    nifti::write_label_map(&path, &sample_map(), LabelConvention::ImageChd).unwrap();
    assert_eq!(
        nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap(),
        sample_map()
    );
    let names: Vec<String> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, ["keep.nii.gz"], "no temporary files remain");
}

// ---------------------------------------------------------------------------
// Resampling

/// A map with pseudo-random labels (every voxel its own value, so any
/// off-by-one in the sampling shows).
fn noisy_map(dims: [usize; 3], affine: Matrix4<f64>) -> LabelMap {
    let mut map = LabelMap::new(dims, affine);
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for v in map.data.iter_mut() {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        *v = (state % 8) as u8;
    }
    map
}

/// Checks every output voxel whose nearest input voxel is unambiguous
/// against a direct lookup; returns how many were checked.
fn check_nearest(input: &LabelMap, out: &LabelMap) -> usize {
    let inv = input.affine.try_inverse().unwrap();
    let mut checked = 0;
    for k in 0..out.dims[2] {
        for j in 0..out.dims[1] {
            for i in 0..out.dims[0] {
                let w = out.world([i as f64, j as f64, k as f64]);
                let p = inv * Vector4::new(w[0], w[1], w[2], 1.0);
                let p = [p[0], p[1], p[2]];
                if p.iter().any(|x| (x - x.floor() - 0.5).abs() < 0.01) {
                    continue; // a tie between two input voxels
                }
                let idx = p.map(|x| x.round());
                let inside = (0..3).all(|a| idx[a] >= 0.0 && idx[a] < input.dims[a] as f64);
                let expected = if inside {
                    input.get(idx[0] as usize, idx[1] as usize, idx[2] as usize)
                } else {
                    0
                };
                assert_eq!(
                    out.get(i, j, k),
                    expected,
                    "output voxel ({i}, {j}, {k}), input index {p:?}"
                );
                checked += 1;
            }
        }
    }
    checked
}

#[test]
fn resampling_onto_the_same_grid_is_the_identity() {
    let map = noisy_map([6, 5, 4], sample_map().affine);
    let same = resample::resample_to_grid(&map, map.dims, map.affine);
    assert_eq!(same, map);
}

#[test]
fn isotropic_resampling_handles_permuted_flipped_and_rotated_affines() {
    let permuted = Matrix4::new(
        0.0, 0.0, -1.3, 20.0, //
        0.7, 0.0, 0.0, -5.0, //
        0.0, -0.9, 0.0, 3.0, //
        0.0, 0.0, 0.0, 1.0,
    );
    let rotated = affine_from(
        rotation([0.2, 1.0, -0.4], 2.2) * Matrix3::from_diagonal(&[0.9, -0.6, 1.4].into()),
        [-50.0, 12.0, 7.5],
    );
    for (name, affine) in [("permuted", permuted), ("rotated", rotated)] {
        let input = noisy_map([9, 7, 6], affine);
        let spacing = 0.35;
        let out = resample::resample_isotropic(&input, spacing);
        // An axis-aligned RAS+ grid of the requested spacing.
        let expected_lin = Matrix3::from_diagonal_element(spacing);
        assert!(
            (out.affine.fixed_view::<3, 3>(0, 0) - expected_lin)
                .abs()
                .max()
                < 1e-12,
            "{name}"
        );
        // It covers every input voxel centre.
        let inv = out.affine.try_inverse().unwrap();
        for corner in 0..8 {
            let ijk = [0, 1, 2].map(|a| {
                if corner & (1 << a) != 0 {
                    input.dims[a] as f64 - 1.0
                } else {
                    0.0
                }
            });
            let w = input.world(ijk);
            let p = inv * Vector4::new(w[0], w[1], w[2], 1.0);
            for a in 0..3 {
                assert!(
                    p[a] > -1e-6 && p[a] < out.dims[a] as f64 - 1.0 + 1e-6,
                    "{name}: corner {corner} outside"
                );
            }
        }
        // Every unambiguous output voxel holds the nearest input label.
        let checked = check_nearest(&input, &out);
        assert!(
            checked > out.len() / 2,
            "{name}: only {checked} of {} voxels checked",
            out.len()
        );
    }
}

// ---------------------------------------------------------------------------
// The real map

#[test]
fn real_map_matches_the_measured_facts() {
    let Some(map) = real_map() else {
        return;
    };
    assert_eq!(map.dims, [512, 512, 248]);
    let mut expected = [0usize; 8];
    expected[0] = 61_453_339;
    for (s, n) in [
        (Structure::Myo, 587_846),
        (Structure::LA, 654_449),
        (Structure::LV, 328_788),
        (Structure::RA, 764_396),
        (Structure::RV, 448_937),
        (Structure::Ao, 321_623),
        (Structure::PA, 452_334),
    ] {
        expected[s.label() as usize] = n;
    }
    assert_eq!(map.label_counts(), expected);
    let affine = Matrix4::new(
        -0.488281, 0.0, 0.0, 112.1, //
        0.0, 0.488281, 0.0, -124.5116, //
        0.0, 0.0, 0.625, -179.875, //
        0.0, 0.0, 0.0, 1.0,
    );
    assert!(approx(&map.affine, &affine, 1e-4), "{}", map.affine);
    assert!((map.voxel_volume() - 0.1490115).abs() < 1e-6);

    let hdr = nifti::read_header(&real_data(WH_MAP).unwrap()).unwrap();
    assert!(hdr.gzipped && !hdr.big_endian);
    assert_eq!(hdr.datatype, Datatype::Int16);
    assert_eq!((hdr.qform_code, hdr.sform_code, hdr.xyzt_units), (1, 0, 2));
    assert_eq!((hdr.pixdim[0], hdr.vox_offset), (-1.0, 352));
    assert_eq!(hdr.affine_source, AffineSource::Qform);
    assert_eq!(hdr.scaling(), None);
}

#[test]
fn real_map_round_trips_through_another_convention() {
    let Some(map) = real_map() else {
        return;
    };
    let dir = tempdir();
    let path = dir.path().join("wh-imagechd.nii.gz");
    nifti::write_label_map(&path, map, LabelConvention::ImageChd).unwrap();
    let back = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
    assert_eq!(back.data, map.data);
    assert!(approx(&back.affine, &map.affine, 1e-4));
    let hdr = nifti::read_header(&path).unwrap();
    assert_eq!((hdr.datatype, hdr.pixdim[0]), (Datatype::Uint8, -1.0));
    assert!(
        approx(&hdr.qform_affine(), &map.affine, 1e-4),
        "qform reproduces the original"
    );
    // Read as the wrong convention, the file is refused with a pointer to the right one.
    let err = nifti::read_label_map(&real_data(WH_MAP).unwrap(), LabelConvention::MmwhsRaw)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("wh.nii.gz") && err.contains("`labels` imagechd or `labels` mmwhs"),
        "{err}"
    );
}

#[test]
fn real_map_resampled_to_1mm_keeps_every_volume_within_5_percent() {
    let Some(map) = real_map() else {
        return;
    };
    let out = resample::resample_isotropic(map, 1.0);
    assert_eq!(out.spacing(), [1.0, 1.0, 1.0]);
    let before = map.label_counts();
    let after = out.label_counts();
    for s in Structure::ALL {
        let v_in = before[s.label() as usize] as f64 * map.voxel_volume();
        let v_out = after[s.label() as usize] as f64 * out.voxel_volume();
        let rel = (v_out - v_in).abs() / v_in;
        assert!(
            rel < 0.05,
            "{s}: {v_in:.0} mm^3 -> {v_out:.0} mm^3 ({:.2} %)",
            rel * 100.0
        );
    }
}

#[test]
fn gzip_is_inflated_only_as_far_as_the_header_says_and_sizes_are_checked_first() {
    let dir = tempfile::tempdir().unwrap();
    let raw = RawNifti::new([3, 2, 2], 2, LABELS.to_vec(), false);
    // Padding after the voxel data is read (CRCs checked) but not kept; a
    // stream with more than 64 MiB of it (a "zip bomb" of zeros) is an
    // error, not 8 GiB of memory.
    let mut bytes = raw.bytes();
    bytes.extend_from_slice(&[0u8; 1000]);
    let path = dir.path().join("padded.nii.gz");
    fs::write(&path, gzip(&bytes)).unwrap();
    let map = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap();
    assert_eq!(map.data, LABELS.to_vec());
    let refused = |name: &str, bytes: &[u8], why: &str| {
        let path = dir.path().join(name);
        fs::write(&path, bytes).unwrap();
        let e = nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap_err();
        let e = e.to_string();
        assert!(e.contains(name) && e.contains(why), "{e}");
    };
    let mut bomb = gzip(&raw.bytes());
    bomb.extend_from_slice(&gzip(&vec![0u8; 65 << 20]));
    refused("bomb.nii.gz", &bomb, "beyond the voxel data");
    // A header announcing more voxel data than the reader accepts is an
    // error before anything large is allocated or inflated.
    let mut huge = RawNifti::new([4096, 4096, 4096], 2, LABELS.to_vec(), false);
    huge.dim[1..4].copy_from_slice(&[4096, 4096, 4096]);
    refused("huge.nii.gz", &gzip(&huge.bytes()), "GiB of voxel data");
}
