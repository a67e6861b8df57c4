//! The figures an nnU-Net export of synthetic pairs is judged by
//! (`scripts/checks/synth-report DATASET`): per structure, the interior HU mean and
//! standard deviation over all cases against the stated ranges; the blood
//! pool recovered by the half-contrast threshold (Dice); and whether image
//! and label map have the same grid and affine bytes. Exits 1 when any
//! case misses a range, a Dice is below 0.9 or a geometry differs.

use std::collections::BTreeMap;
use std::path::Path;

use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::labelmap::nifti;
use chdmesh::synth::check::{interior_stats, threshold_blood_pool_dice};
use chdmesh::synth::tissue::{
    ct_appearance, Tissue, MEASURED_MEAN_MARGIN_HU, MEASURED_SD_RANGE_HU,
};
use chdmesh::synth::{Appearance, SynthImage};

fn main() {
    let arg = std::env::args()
        .nth(1)
        .expect("usage: synth_report DATASET_DIR");
    let ds = Path::new(&arg);
    let read = |name: &str| std::fs::read(ds.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let appearances: BTreeMap<String, Appearance> =
        serde_json::from_slice(&read("appearance.json")).unwrap();
    let cases_csv = String::from_utf8(read("cases.csv")).unwrap();
    let source: BTreeMap<String, String> = cases_csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[1].to_string())
        })
        .collect();
    let mut failures = 0;
    // structure -> (min mean, max mean, min sd, max sd)
    let mut ranges: BTreeMap<&str, (f64, f64, f64, f64)> = BTreeMap::new();
    let mut dice: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (case, a) in &appearances {
        let lab_path = ds.join("labelsTr").join(format!("{case}.nii.gz"));
        let img_path = ds.join("imagesTr").join(format!("{case}_0000.nii.gz"));
        let map = nifti::read_label_map(&lab_path, LabelConvention::ImageChd).unwrap();
        let (ih, values) = nifti::read_values(&img_path).unwrap();
        let lh = nifti::read_header(&lab_path).unwrap();
        if (ih.dims, ih.srow, ih.quatern, ih.qoffset, ih.pixdim)
            != (lh.dims, lh.srow, lh.quatern, lh.qoffset, lh.pixdim)
        {
            println!("{case}: image and label geometry differ");
            failures += 1;
        }
        let image = SynthImage {
            dims: map.dims,
            affine: map.affine,
            data: values.iter().map(|&v| v as i16).collect(),
            appearance: a.clone(),
        };
        for st in interior_stats(&map, &image) {
            let s: Structure = st.structure.parse().unwrap();
            let r = ct_appearance(Tissue::Heart(s), a.phase.unwrap_or_default());
            let ok_mean = st.mean >= r.mean.0 - MEASURED_MEAN_MARGIN_HU
                && st.mean <= r.mean.1 + MEASURED_MEAN_MARGIN_HU;
            let ok_sd = st.sd >= MEASURED_SD_RANGE_HU.0 && st.sd <= MEASURED_SD_RANGE_HU.1;
            if !(ok_mean && ok_sd) {
                println!(
                    "{case} {s}: mean {:.1} sd {:.1} outside the stated range",
                    st.mean, st.sd
                );
                failures += 1;
            }
            let e = ranges
                .entry(st.structure)
                .or_insert((f64::MAX, f64::MIN, f64::MAX, f64::MIN));
            *e = (
                e.0.min(st.mean),
                e.1.max(st.mean),
                e.2.min(st.sd),
                e.3.max(st.sd),
            );
        }
        let d = threshold_blood_pool_dice(&map, &image);
        if d < 0.9 {
            println!("{case}: blood-pool Dice {d:.3} below 0.9");
            failures += 1;
        }
        dice.entry(source.get(case).cloned().unwrap_or_default())
            .or_default()
            .push(d);
    }
    println!("{} cases", appearances.len());
    println!("| structure | stated mean (HU) | measured means | stated sd | measured sds |");
    println!("|---|---|---|---|---|");
    for s in Structure::ALL {
        if let Some(&(a, b, c, d)) = ranges.get(s.name()) {
            let r = ct_appearance(Tissue::Heart(s), Default::default());
            println!(
                "| {} | {:.0}..{:.0} (±{MEASURED_MEAN_MARGIN_HU:.0}) | {a:.1}..{b:.1} | {:.0}..{:.0} | {c:.1}..{d:.1} |",
                s.name(), r.mean.0, r.mean.1, MEASURED_SD_RANGE_HU.0, MEASURED_SD_RANGE_HU.1
            );
        }
    }
    for (src, v) in &dice {
        let min = v.iter().copied().fold(f64::MAX, f64::min);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "blood-pool Dice ({src}, {} cases): min {min:.3}, mean {mean:.3}",
            v.len()
        );
    }
    println!("{failures} failures");
    std::process::exit(i32::from(failures > 0));
}
