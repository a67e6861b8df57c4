//! The shipped default model (templates/default-model) through the binary:
//! it loads, its type templates mesh, and interpolating Normal -> VSD+ToF
//! with one fixed shape code grows the LV-RV contact monotonically (the
//! paper's Figure 4 as a number), and every training type's template is
//! diagnosed as its own type. Also checks that `fit` refuses a label
//! map with an empty structure with a clear error.

use std::path::Path;

use crate::util::{chdmesh, real_data, DEFAULT_MODEL as MODEL, WH_MAP};
use chdmesh::anatomy::{LabelConvention, Structure};
use chdmesh::labelmap::nifti;
use chdmesh::topology;

#[test]
fn interpolating_normal_to_tof_grows_the_ventricular_contact() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("interp");
    let cache = tmp.path().join("cache");
    let o = chdmesh(&[
        "interpolate",
        "--model",
        MODEL,
        "--from-type",
        "Normal",
        "--to-type",
        "VSD+ToF",
        "--steps",
        "5",
        "--out",
        out.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lv = Structure::LV.label() as usize;
    let rv = Structure::RV.label() as usize;
    let areas: Vec<f64> = (0..5)
        .map(|k| {
            let f = out.join(format!("step_{k:02}")).join("labels.nii.gz");
            let map = nifti::read_label_map(&f, LabelConvention::ImageChd).unwrap();
            topology::contact_areas(&map)[lv][rv]
        })
        .collect();
    eprintln!("LV-RV contact along Normal -> VSD+ToF (mm^2): {areas:?}");
    // Monotone up to the rasterisation's noise: the contact is counted in
    // voxel faces (1.5625 mm^2) of each step's own 1.25 mm label map, so a
    // fully open defect's area moves by a few faces between steps. The
    // shipped model measures [0, 76.6, 334.4, 362.5, 448.4] (strictly
    // monotone); the previous one ended 4 faces (3 %) below its 4th step.
    let tolerance = 0.05 * areas.iter().cloned().fold(0.0, f64::max);
    assert!(
        areas.windows(2).all(|w| w[1] >= w[0] - tolerance),
        "not monotone: {areas:?}"
    );
    assert!(
        areas[0] < topology::DEFAULT_MIN_CONTACT_MM2,
        "the Normal end has a VSD: {areas:?}"
    );
    assert!(
        areas[4] >= topology::DEFAULT_MIN_CONTACT_MM2,
        "the VSD+ToF end has no VSD: {areas:?}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("interpolation.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 5);
}

#[test]
fn fit_refuses_a_map_with_an_empty_structure() {
    let Some(real) = real_data(WH_MAP) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let mut map = nifti::read_label_map(&real, LabelConvention::ImageChd).unwrap();
    for l in map.data.iter_mut() {
        if *l == Structure::PA.label() {
            *l = 0;
        }
    }
    let f = tmp.path().join("no_pa.nii.gz");
    nifti::write_label_map(&f, &map, LabelConvention::ImageChd).unwrap();
    let o = chdmesh(&[
        "fit",
        "--model",
        MODEL,
        f.to_str().unwrap(),
        "--diagnosis",
        "Normal",
        "-o",
        tmp.path().join("fit").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("no_pa.nii.gz") && err.contains("PA"), "{err}");
    assert!(
        !tmp.path().join("fit").exists(),
        "nothing written on a refused input"
    );
}

/// Issue 4's check on the shipped model: the type template of every CHD
/// type in its training data, turned into a label map as the template stage
/// meshes it (128^3, argmax channel, background below 0.5, the largest
/// component of each structure), is diagnosed as its own type.
#[test]
fn every_training_type_template_is_diagnosed_as_its_own_type() {
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(Path::new(MODEL).join("config.json")).unwrap())
            .unwrap();
    let mut types: Vec<&str> = config["diagnoses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_str().unwrap())
        .collect();
    types.sort();
    types.dedup();
    assert!(
        types.len() >= 7,
        "the default cohort has 14 types in training: {types:?}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let mut wrong = Vec::new();
    for t in &types {
        let f = tmp.path().join(format!("{}.nii.gz", t.replace('+', "_")));
        let f = f.to_str().unwrap();
        let o = chdmesh(&[
            "type-template",
            "--model",
            MODEL,
            "--type",
            t,
            "-o",
            f,
            "--size",
            "128",
            "--largest-component",
        ]);
        assert!(
            o.status.success(),
            "{t}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let o = chdmesh(&["diagnose", f, "--json"]);
        assert!(
            o.status.success(),
            "{t}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let got = got["diagnosis"].as_str().unwrap().to_string();
        if chdmesh(&["diagnose", f, "--expect", t]).status.code() != Some(0) {
            wrong.push(format!("{t} read as {got}"));
        }
    }
    assert!(
        wrong.is_empty(),
        "type templates diagnosed as another type: {wrong:?}"
    );
}
