//! Synthetic images (`synth-image`, `nnunet-export`, `phantom --image`):
//! intensities within their stated ranges, the blood pool recovered by a
//! threshold, determinism, the nnU-Net layout, and bad input.

use std::fs;

use chdmesh::base::anatomy::{Diagnosis, LabelConvention, Structure};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::{nifti, resample, LabelMap};
use chdmesh::phantom::{generate_subject, imagechd_mix, CohortOptions, SubjectPlan};
use chdmesh::synth::check::{interior_stats, threshold_blood_pool_dice};
use chdmesh::synth::tissue::{
    ct_appearance, ContrastPhase, Tissue, MEASURED_MEAN_MARGIN_HU, MEASURED_SD_RANGE_HU,
};
use chdmesh::synth::{synthesize, ImageMode, SynthImage, SynthOptions};

use crate::util::{chdmesh, chdmesh_ok, real_map};

fn phantom_of(d: Diagnosis, index: usize) -> LabelMap {
    let plan = SubjectPlan {
        name: format!("p{index}"),
        index,
        diagnosis: d,
        split: Split::Train,
    };
    generate_subject(&plan, &CohortOptions::default())
        .unwrap()
        .1
}

/// Every structure's interior mean within its drawn range (widened by the
/// stated margin) and its deviation within the stated range; the blood
/// pool recovered by the half-contrast threshold at Dice >= 0.9.
#[track_caller]
fn check_ct_image(what: &str, map: &LabelMap, image: &SynthImage) -> f64 {
    for st in interior_stats(map, image) {
        let s: Structure = st.structure.parse().unwrap();
        let r = ct_appearance(Tissue::Heart(s), ContrastPhase::Biphasic);
        let (lo, hi) = (
            r.mean.0 - MEASURED_MEAN_MARGIN_HU,
            r.mean.1 + MEASURED_MEAN_MARGIN_HU,
        );
        assert!(st.voxels > 50, "{what} {s}: {} interior voxels", st.voxels);
        assert!(
            st.mean >= lo && st.mean <= hi,
            "{what} {s}: mean {:.1} HU outside {lo}..{hi}",
            st.mean
        );
        let (slo, shi) = MEASURED_SD_RANGE_HU;
        assert!(
            st.sd >= slo && st.sd <= shi,
            "{what} {s}: sd {:.1} HU outside {slo}..{shi}",
            st.sd
        );
    }
    let dice = threshold_blood_pool_dice(map, image);
    assert!(dice >= 0.9, "{what}: blood pool Dice {dice:.3} below 0.9");
    dice
}

#[test]
fn ct_images_of_every_phantom_type_meet_their_ranges_and_show_the_blood_pool() {
    let opts = SynthOptions::default();
    let mut worst = 1.0f64;
    for (i, (d, _)) in imagechd_mix().into_iter().enumerate() {
        let map = phantom_of(d, i);
        let image = synthesize(&map, &opts, &format!("p{i}")).unwrap();
        assert_eq!((image.dims, image.affine), (map.dims, map.affine));
        worst = worst.min(check_ct_image(&d.to_string(), &map, &image));
    }
    eprintln!("lowest blood-pool Dice over the 14 types: {worst:.3}");
}

#[test]
fn a_ct_image_of_the_real_heart_meets_its_ranges() {
    let Some(real) = real_map() else { return };
    let map = resample::resample_isotropic(real, 1.25);
    let image = synthesize(&map, &SynthOptions::default(), "wh").unwrap();
    let dice = check_ct_image("real heart", &map, &image);
    eprintln!("real heart: blood-pool Dice {dice:.3}");
    // The body: lungs, fat and bone around the heart, air outside.
    let min = *image.data.iter().min().unwrap();
    let max = *image.data.iter().max().unwrap();
    assert!(
        min < -900 && max > 900,
        "HU range {min}..{max}: no air or no bone"
    );
}

#[test]
fn same_seed_gives_the_same_bytes_and_another_seed_differs() {
    let map = phantom_of("VSD+ToF".parse().unwrap(), 3);
    let dir = tempfile::tempdir().unwrap();
    for mode in [ImageMode::Ct, ImageMode::Random] {
        let bytes = |seed: u64, name: &str| {
            let o = SynthOptions {
                mode,
                seed,
                ..SynthOptions::default()
            };
            let path = dir.path().join(name);
            synthesize(&map, &o, "case").unwrap().write(&path).unwrap();
            fs::read(path).unwrap()
        };
        let a = bytes(5, "a.nii.gz");
        assert_eq!(
            a,
            bytes(5, "b.nii.gz"),
            "{mode}: same seed, different bytes"
        );
        assert_ne!(a, bytes(6, "c.nii.gz"), "{mode}: another seed, same bytes");
    }
}

#[test]
fn random_mode_randomises_contrast_and_stays_in_its_range() {
    let map = phantom_of(Diagnosis::NORMAL, 0);
    let draws: Vec<SynthImage> = (0..3)
        .map(|seed| {
            let o = SynthOptions {
                mode: ImageMode::Random,
                seed,
                ..SynthOptions::default()
            };
            synthesize(&map, &o, "r").unwrap()
        })
        .collect();
    for im in &draws {
        assert!(im.data.iter().all(|&v| (0..=1000).contains(&v)));
        assert_eq!(im.appearance.units, "arbitrary");
    }
    // The order of the structures' brightness changes between seeds.
    let order = |im: &SynthImage| {
        let stats = interior_stats(&map, im);
        let mut idx: Vec<usize> = (0..stats.len()).collect();
        idx.sort_by(|&a, &b| stats[a].mean.total_cmp(&stats[b].mean));
        idx
    };
    let orders: Vec<_> = draws.iter().map(order).collect();
    assert!(
        orders[0] != orders[1] || orders[1] != orders[2],
        "{orders:?}"
    );
}

#[test]
fn synth_image_cli_writes_an_image_on_the_map_grid_and_a_preview() {
    let dir = tempfile::tempdir().unwrap();
    let map = phantom_of("VSD".parse().unwrap(), 1);
    let labels = dir.path().join("l.nii.gz");
    nifti::write_label_map(&labels, &map, LabelConvention::ImageChd).unwrap();
    let (l, img, rec, png) = (
        labels.to_str().unwrap(),
        dir.path().join("i.nii.gz"),
        dir.path().join("i.json"),
        dir.path().join("p.png"),
    );
    chdmesh_ok(&[
        "synth-image",
        l,
        "-o",
        img.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
        "--seed",
        "2",
    ]);
    let (hdr, values) = nifti::read_values(&img).unwrap();
    assert_eq!(hdr.dims, map.dims);
    assert_eq!(
        hdr.affine_mm(),
        nifti::read_header(&labels).unwrap().affine_mm()
    );
    assert_eq!(values.len(), map.len());
    let record: serde_json::Value = serde_json::from_slice(&fs::read(&rec).unwrap()).unwrap();
    assert_eq!(record["mode"], "ct");
    assert_eq!(record["phase"], "biphasic");
    chdmesh_ok(&[
        "preview",
        l,
        "--image",
        img.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]);
    assert!(fs::metadata(&png).unwrap().len() > 1000);
    // An underlay on another grid is refused.
    let other = dir.path().join("o.nii.gz");
    nifti::write_label_map(
        &other,
        &LabelMap::isotropic([8, 8, 8], 1.0, [0.0; 3]),
        LabelConvention::ImageChd,
    )
    .unwrap();
    let out = chdmesh(&[
        "preview",
        l,
        "--image",
        other.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("grid"));
}

#[test]
fn synth_image_refuses_bad_input_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out_img = dir.path().join("img.nii.gz");
    let o = out_img.to_str().unwrap();
    // Labels outside the convention: value 9 in an ImageCHD map.
    let raw = crate::util::RawNifti::new([6, 6, 6], 2, vec![9; 216], false);
    let bad = raw.write(dir.path(), "nine.nii");
    // A 2-D file (dim[0] = 2), and a 3-D one of a single slice.
    let mut two_d = crate::util::RawNifti::new([6, 6, 1], 2, vec![1; 36], false);
    two_d.dim[0] = 2;
    let two_d = two_d.write(dir.path(), "two_d.nii");
    let mut flat = LabelMap::isotropic([12, 12, 1], 1.0, [0.0; 3]);
    flat.data[40] = 1;
    let flat_path = dir.path().join("flat.nii.gz");
    nifti::write_label_map(&flat_path, &flat, LabelConvention::ImageChd).unwrap();
    let missing = dir.path().join("no/such/folder/img.nii.gz");
    let good = dir.path().join("good.nii.gz");
    nifti::write_label_map(
        &good,
        &phantom_of(Diagnosis::NORMAL, 0),
        LabelConvention::ImageChd,
    )
    .unwrap();
    let cases: [(&[&str], &str); 5] = [
        (&["synth-image", bad.to_str().unwrap(), "-o", o], "nine.nii"),
        (&["synth-image", two_d.to_str().unwrap(), "-o", o], "2-D"),
        (
            &["synth-image", flat_path.to_str().unwrap(), "-o", o],
            "2-D",
        ),
        (
            &[
                "synth-image",
                good.to_str().unwrap(),
                "-o",
                missing.to_str().unwrap(),
            ],
            "does not exist",
        ),
        (
            &[
                "synth-image",
                good.to_str().unwrap(),
                "-o",
                o,
                "--noise",
                "nan",
            ],
            "noise",
        ),
    ];
    for (args, expect) in cases {
        let out = chdmesh(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: '{expect}' not in: {err}");
        assert!(
            !out_img.exists() && !missing.exists(),
            "{args:?} wrote a file"
        );
    }
    // Nothing half-written is left in the folder either.
    let left: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 4, "{left:?}");
}

#[test]
fn phantom_images_and_the_nnunet_export_share_grids_and_refuse_to_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let cohort = dir.path().join("cohort");
    let c = cohort.to_str().unwrap();
    chdmesh_ok(&[
        "phantom",
        "--out",
        c,
        "--n",
        "4",
        "--size",
        "64",
        "--spacing",
        "2.5",
        "--image",
        "ct",
    ]);
    for s in ["phantom_0001", "phantom_0004"] {
        let img = nifti::read_header(&cohort.join("images").join(format!("{s}.nii.gz"))).unwrap();
        let lab = nifti::read_header(&cohort.join("labels").join(format!("{s}.nii.gz"))).unwrap();
        assert_eq!(
            (img.dims, img.srow, img.quatern),
            (lab.dims, lab.srow, lab.quatern),
            "{s}"
        );
    }
    assert!(cohort.join("images/appearance.json").is_file());
    let ds = dir.path().join("Dataset042_CHD");
    let d = ds.to_str().unwrap();
    chdmesh_ok(&[
        "nnunet-export",
        "--out",
        d,
        "--phantoms",
        c,
        "--fov-mm",
        "200",
    ]);
    let json: serde_json::Value =
        serde_json::from_slice(&fs::read(ds.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(json["numTraining"], 4);
    assert_eq!(json["file_ending"], ".nii.gz");
    assert_eq!(json["channel_names"]["0"], "CT");
    assert_eq!(json["labels"]["background"], 0);
    for s in Structure::ALL {
        assert_eq!(json["labels"][s.name()], s.label() as u64);
    }
    let rows = chdmesh::labelmap::dataset::CohortDir::new(&cohort)
        .read_table()
        .unwrap();
    assert_eq!(
        json["chd_types"]["case_0000"],
        rows[0].diagnosis.to_string()
    );
    let lab = nifti::read_label_map(
        &ds.join("labelsTr/case_0002.nii.gz"),
        LabelConvention::ImageChd,
    )
    .unwrap();
    let img = nifti::read_header(&ds.join("imagesTr/case_0002_0000.nii.gz")).unwrap();
    assert_eq!(lab.dims, [80, 80, 80], "padded to 200 mm at 2.5 mm");
    assert_eq!(img.dims, lab.dims);
    // The padded map keeps the phantom's voxels.
    let src = nifti::read_label_map(
        &cohort.join("labels/phantom_0003.nii.gz"),
        LabelConvention::ImageChd,
    )
    .unwrap();
    assert_eq!(lab.label_counts()[1..], src.label_counts()[1..]);
    // An existing dataset is never overwritten; a badly named one is refused.
    let again = chdmesh(&["nnunet-export", "--out", d, "--phantoms", c]);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    let bad = chdmesh(&[
        "nnunet-export",
        "--out",
        dir.path().join("CHD").to_str().unwrap(),
        "--phantoms",
        c,
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("DatasetXXX_Name"));
}
