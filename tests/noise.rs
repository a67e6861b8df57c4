//! `diagnose` against segmentation noise: a corpus of noisy variants of the
//! real normal heart (`wh.nii.gz`, at its own 0.49 x 0.49 x 0.625 mm grid,
//! cropped around the heart): boundary flips, 1-3 voxel bridges, edge-
//! connected fragments, islands, and spurious contact sheets between every
//! two neighbouring blood pools. Every variant must stay Normal, and the
//! corpus must hold spurious contacts that an absolute area threshold alone
//! would have counted (else it would not test the rules).

use chdmesh::base::anatomy::{Diagnosis, Structure};
use chdmesh::base::rng::hashed;
use chdmesh::diagnose::{analyse, contact_areas, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::messy::{self, add_contact_sheets, Defect};
use chdmesh::labelmap::{Crop, LabelMap};
use rayon::prelude::*;

use crate::util::real_map;

/// The real map cropped to its heart plus 8 voxels.
fn real_heart() -> Option<LabelMap> {
    let map = real_map()?;
    Some(Crop::around(map, |l| l != 0, [8; 3]).unwrap().extract(map))
}

/// Blood-pool pairs the rules read that do not touch in the clean heart.
const PAIRS: [(Structure, Structure); 6] = {
    use Structure::*;
    [(RV, Ao), (LV, PA), (LA, RA), (RA, Ao), (LA, PA), (LV, RV)]
};

fn variants(clean: &LabelMap) -> Vec<(String, LabelMap)> {
    let rng = |name: &str, seed: u64| hashed(b"chdmesh-noise-corpus", seed, name, &[]);
    let mut out: Vec<(String, LabelMap)> = Vec::new();
    for defect in [
        Defect::BoundaryFlips,
        Defect::Bridges,
        Defect::EdgeFragments,
        Defect::Islands,
    ] {
        for seed in 0..3 {
            let m = messy::messy_variant(clean, defect, &mut rng(defect.name(), seed));
            out.push((format!("{} #{seed}", defect.name()), m));
        }
    }
    out.push((
        "30 bridges".into(),
        messy::add_bridges(clean, 30, &mut rng("bridges", 9)),
    ));
    for (a, b) in PAIRS {
        for (x, y) in [(a, b), (b, a)] {
            let m = add_contact_sheets(
                clean,
                x.label(),
                y.label(),
                3,
                &mut rng("sheet", x.label() as u64 * 8 + y.label() as u64),
            );
            out.push((format!("sheets of {x} on {y}"), m));
        }
    }
    let mut all = messy::flip_boundary_voxels(clean, 0.05, &mut rng("all-flips", 0));
    all = messy::add_bridges(&all, 10, &mut rng("all-bridges", 0));
    all = messy::add_edge_fragments(&all, 10, &mut rng("all-fragments", 0));
    all = messy::add_islands(&all, 10, &mut rng("all-islands", 0));
    for (a, b) in PAIRS {
        all = add_contact_sheets(
            &all,
            a.label(),
            b.label(),
            2,
            &mut rng("all-sheets", a.label() as u64),
        );
    }
    out.push(("everything at once".into(), all));
    out
}

#[test]
fn segmentation_noise_cannot_flip_the_real_hearts_diagnosis() {
    let Some(clean) = real_heart() else { return };
    assert!(analyse(&clean, DEFAULT_MIN_CONTACT_MM2).is(&Diagnosis::NORMAL));
    let corpus = variants(&clean);
    let results: Vec<(String, bool, String, f64)> = corpus
        .par_iter()
        .map(|(name, m)| {
            let r = analyse(m, DEFAULT_MIN_CONTACT_MM2);
            let area = contact_areas(m);
            let spurious = PAIRS
                .iter()
                .map(|(a, b)| area[a.label() as usize][b.label() as usize])
                .fold(0.0, f64::max);
            (
                name.clone(),
                r.is(&Diagnosis::NORMAL),
                r.diagnosis_text(),
                spurious,
            )
        })
        .collect();
    let mut above = 0;
    for (name, ok, d, spurious) in &results {
        eprintln!("{name:<28} {d:<10} largest spurious contact {spurious:>6.1} mm^2");
        above += usize::from(*spurious >= DEFAULT_MIN_CONTACT_MM2);
        assert!(ok, "{name}: diagnosed {d}");
    }
    eprintln!(
        "{} variants, {above} with a spurious contact of at least {DEFAULT_MIN_CONTACT_MM2} mm^2",
        results.len()
    );
    assert!(above >= 3, "only {above} variants test the contact rules");
}

#[test]
fn an_empty_map_or_a_missing_structure_is_not_a_heart() {
    let empty = LabelMap::isotropic([10, 10, 10], 1.0, [0.0; 3]);
    let r = analyse(&empty, DEFAULT_MIN_CONTACT_MM2);
    assert!(!r.heart && r.missing.len() == Structure::COUNT);
    assert!(!r.is(&Diagnosis::NORMAL));
    assert!(r.diagnosis_text().starts_with("not a heart"));
    let Some(clean) = real_heart() else { return };
    let mut no_pa = clean.clone();
    no_pa
        .data
        .iter_mut()
        .filter(|l| **l == Structure::PA.label())
        .for_each(|l| *l = 0);
    let r = analyse(&no_pa, DEFAULT_MIN_CONTACT_MM2);
    assert_eq!(r.missing, vec![Structure::PA]);
    assert!(
        !r.is(&r.diagnosis),
        "a map without its PA passed as {}",
        r.diagnosis
    );
}

#[test]
fn diagnose_cli_refuses_an_empty_map_and_explains_its_decisions() {
    use chdmesh::base::anatomy::LabelConvention;
    use chdmesh::labelmap::nifti;
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.nii.gz");
    nifti::write_label_map(
        &empty,
        &LabelMap::isotropic([8, 8, 8], 1.0, [0.0; 3]),
        LabelConvention::ImageChd,
    )
    .unwrap();
    let out = crate::util::chdmesh(&["diagnose", empty.to_str().unwrap(), "--expect", "Normal"]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "an empty map passed --expect Normal"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("not a heart"));
    let Some(real) = crate::util::real_arg(crate::util::WH_MAP) else {
        return;
    };
    let out = crate::util::chdmesh_ok(&["diagnose", &real, "--labels", "mmwhs", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (v["diagnosis"].as_str(), v["heart"].as_bool()),
        (Some("Normal"), Some(true))
    );
    let ao = &v["why"]["aorta"];
    assert_eq!(ao["from"], serde_json::json!(["LV"]));
    assert!(ao["lv_share"].as_f64().unwrap() > 0.9 && ao["lv"]["counts"] == true);
    assert_eq!(v["why"]["vsd"]["counts"], false);
}
