//! The shipped default model (models/default-model) through the binary:
//! it loads, its type templates mesh, and interpolating Normal -> VSD+ToF
//! with one fixed shape code grows the LV-RV contact monotonically (the
//! paper's Figure 4 as a number), and every training type's template is
//! diagnosed as its own type. Also checks that `fit` refuses a label
//! map with an empty structure with a clear error, and what `template`
//! reports.

use std::path::Path;

use crate::util::{chdmesh, chdmesh_ok, real_data, DEFAULT_MODEL as MODEL, WH_MAP};
use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::diagnose;
use chdmesh::labelmap::nifti;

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
            diagnose::contact_areas(&map)[lv][rv]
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
        areas[0] < diagnose::DEFAULT_MIN_CONTACT_MM2,
        "the Normal end has a VSD: {areas:?}"
    );
    assert!(
        areas[4] >= diagnose::DEFAULT_MIN_CONTACT_MM2,
        "the VSD+ToF end has no VSD: {areas:?}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("interpolation.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 5);
}

/// `chdmesh template` on the shipped model: its report names the
/// template's diagnosis and how far its vertices reach into the cube, and a
/// template inside the trained region is not warned about.
#[test]
fn the_template_command_reports_its_diagnosis_and_cube_reach() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = concat!(env!("CARGO_MANIFEST_DIR"), "/target/conforming-cache");
    let out = tmp.path().join("normal");
    let o = chdmesh_ok(&[
        "template",
        "--model",
        MODEL,
        "--type",
        "Normal",
        "--cache",
        cache,
        "-o",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("warning"), "{err}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["diagnosis_of_template"], "Normal");
    let reach = report["cube_reach"].as_f64().unwrap();
    assert!(
        (0.3..chdmesh::generate::template::CUBE_REACH_WARNING).contains(&reach),
        "{reach}"
    );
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
/// type in its training data, turned into the label map the template stage
/// meshes (the default coarse-to-fine evaluation to 128^3, argmax channel,
/// background below 0.5, the largest component of each structure), is
/// diagnosed as its own type. The `type-template` command's full
/// evaluation of one type (64^3) reads the same, through the binary.
#[test]
fn every_training_type_template_is_diagnosed_as_its_own_type() {
    use chdmesh::base::anatomy::Diagnosis;
    use chdmesh::generate::TemplateOptions;
    let _rng = crate::util::torch_rng();
    let m = chdmesh::model::checkpoint::load(Path::new(MODEL)).unwrap();
    let mut names = m.config.diagnoses.clone();
    names.sort();
    names.dedup();
    let types: Vec<Diagnosis> = names.iter().map(|t| t.parse().unwrap()).collect();
    assert!(
        types.len() >= 7,
        "the default cohort has 14 types in training: {types:?}"
    );
    let grid = TemplateOptions::default();
    let mut wrong = Vec::new();
    for t in &types {
        let mut map = chdmesh::model::template::type_template_refined(
            &m.model,
            &m.config.mapping,
            t,
            grid.coarse,
            grid.levels,
        )
        .map;
        diagnose::keep_largest_components(&mut map);
        let r = diagnose::analyse(&map, diagnose::DEFAULT_MIN_CONTACT_MM2);
        if !r.is(t) {
            wrong.push(format!("{t} read as {}", r.reading()));
        }
    }
    assert!(
        wrong.is_empty(),
        "type templates diagnosed as another type: {wrong:?}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("VSD_ToF.nii.gz");
    let f = f.to_str().unwrap();
    let args = [
        "--type",
        "VSD+ToF",
        "-o",
        f,
        "--size",
        "128",
        "--largest-component",
    ];
    chdmesh_ok(&[&["type-template", "--model", MODEL][..], &args[..]].concat());
    let o = chdmesh(&["diagnose", f, "--expect", "VSD+ToF"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

/// The flow stage's push inverts the map the model was trained with: a
/// type-space point pushed to patient space by `flow::push_points`, then
/// taken back the training way (`tanh(flow^-1(p))`), lands where it
/// started, up to the 5 Euler steps' inverse error. The reference's mesh
/// generation pushes the template coordinates without their atanh; it
/// misses by millimetres and shrinks every generated heart (a training
/// subject's own code gave 398 mL against its 561 mL).
#[test]
fn the_push_inverts_the_trained_map() {
    use chdmesh::generate::{flow, CodeSource};
    let m = chdmesh::model::checkpoint::load(Path::new(MODEL)).unwrap();
    let map = &m.config.mapping;
    let code =
        flow::shape_code(&m, &CodeSource::Subject(m.config.subjects[0].clone()), 0, 0).unwrap();
    // A lattice over the heart's part of type space (|cube| <= 0.6).
    let t = |i: usize| -0.6 + 1.2 * i as f64 / 9.0;
    let cube: Vec<[f64; 3]> = (0..1000)
        .map(|n| [t(n % 10), t(n / 10 % 10), t(n / 100)])
        .collect();
    let type_mm: Vec<[f64; 3]> = cube.iter().map(|p| map.to_mm(*p)).collect();
    let ours = flow::push_points(&m.model, map, &code, &type_mm).unwrap();
    let reference = cube_flow(&m.model, &code, &cube, false)
        .iter()
        .map(|p| map.to_mm(*p))
        .collect();
    let miss = |patient: Vec<[f64; 3]>| {
        let cube: Vec<[f64; 3]> = patient.iter().map(|p| map.to_cube(*p)).collect();
        let mut d: Vec<f64> = cube_flow(&m.model, &code, &cube, true)
            .iter()
            .zip(&type_mm)
            .map(|(b, a)| {
                let b = map.to_mm(b.map(f64::tanh));
                (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        (d[d.len() / 2], d[d.len() - 1])
    };
    let (ours, reference) = (miss(ours), miss(reference));
    eprintln!(
        "round-trip miss (median, largest), mm: ours {ours:.3?}, without the atanh {reference:.3?}"
    );
    assert!(
        ours.0 < 0.2 && ours.1 < 1.5,
        "pushed points miss their origin: {ours:.3?} mm"
    );
    assert!(
        reference.0 > 5.0 * ours.0,
        "the atanh should matter: {reference:.3?} against {ours:.3?}"
    );
}

/// A flow whose weights are scaled by 1e6 (a broken checkpoint) sends
/// vertices far beyond the model's cube: the push says so at once, with a
/// typed error, instead of the later stages spinning on absurd grids.
#[test]
fn a_diverging_flow_is_an_error_at_the_push() {
    use chdmesh::generate::{flow, CodeSource};
    let _rng = crate::util::torch_rng();
    let m = chdmesh::model::checkpoint::load(Path::new(MODEL)).unwrap();
    let map = &m.config.mapping;
    let code =
        flow::shape_code(&m, &CodeSource::Subject(m.config.subjects[0].clone()), 0, 0).unwrap();
    let points: Vec<[f64; 3]> = (0..64)
        .map(|n| {
            map.to_mm([
                0.1 * (n % 4) as f64,
                0.1 * (n / 4 % 4) as f64,
                0.1 * (n / 16) as f64,
            ])
        })
        .collect();
    assert!(flow::push_points(&m.model, map, &code, &points).is_ok());
    tch::no_grad(|| {
        for (name, mut t) in m.vs.variables() {
            if name.starts_with("shape.flow") {
                let _ = t.g_mul_scalar_(1e6);
            }
        }
    });
    match flow::push_points(&m.model, map, &code, &points) {
        Err(chdmesh::Error::FlowDiverged { beyond, of, .. }) => {
            assert!(beyond > 0 && of == points.len(), "{beyond} of {of}")
        }
        other => panic!("expected FlowDiverged, got {:?}", other.map(|v| v.len())),
    }
}

/// `model.flow` of cube points (no tanh, no atanh).
fn cube_flow(
    model: &chdmesh::model::network::Sdf4chd,
    code: &tch::Tensor,
    cube: &[[f64; 3]],
    inverse: bool,
) -> Vec<[f64; 3]> {
    let flat: Vec<f32> = cube.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let out = tch::no_grad(|| {
        let p = tch::Tensor::from_slice(&flat).view([1, -1, 3]);
        model
            .flow(&p, code, inverse)
            .to_kind(tch::Kind::Double)
            .view([-1])
    });
    Vec::<f64>::try_from(out)
        .unwrap()
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}

/// `fit --mesh` fits a map and writes its patient-specific mesh in one
/// command: `OUT/mesh/Normal_0000/` with the exports asked for, its label
/// map on the fitted map's grid and the fit's placement in its record. An
/// export flag without `--mesh` is refused before any work.
#[test]
fn fit_with_mesh_writes_the_patients_mesh_in_its_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let map = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/anatomy/wh-1.25mm.nii.gz"
    );
    let cache = concat!(env!("CARGO_MANIFEST_DIR"), "/target/conforming-cache");
    let out = tmp.path().join("fit");
    let o = out.to_str().unwrap();
    let fit = |extra: &[&str]| {
        let mut args = vec![
            "fit",
            "--model",
            MODEL,
            map,
            "--diagnosis",
            "Normal",
            "-o",
            o,
            "--iterations",
            "3",
            "--points",
            "512",
            "--cache",
            cache,
        ];
        args.extend_from_slice(extra);
        chdmesh(&args)
    };
    let refused = fit(&["--svmp"]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--mesh"));
    assert!(!out.exists(), "refused before any work");
    let done = fit(&["--mesh", "--svmp"]);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let subject = out.join("mesh/Normal_0000");
    for f in ["labels.nii.gz", "record.json", "volume.vtu", "svmp"] {
        assert!(subject.join(f).exists(), "{f} missing");
    }
    let labels =
        nifti::read_label_map(&subject.join("labels.nii.gz"), LabelConvention::ImageChd).unwrap();
    let input = nifti::read_label_map(Path::new(map), LabelConvention::ImageChd).unwrap();
    assert_eq!(labels.dims, input.dims);
    assert!((labels.affine - input.affine).abs().max() < 1e-4);
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(subject.join("record.json")).unwrap()).unwrap();
    assert!(
        record["placement"]["scale"].as_f64().unwrap() > 0.0,
        "{}",
        record["placement"]
    );
}

/// `training-span` codes keep the training codes' correlations: each lies
/// in the affine span of the training codes (the mean plus a combination
/// of their deviations), is reproducible by seed and index, and varies
/// with the index; `training-stats` codes leave that span.
#[test]
fn training_span_codes_lie_in_the_training_codes_span() {
    use chdmesh::generate::{flow, CodeSource};
    use tch::Kind;
    let m = chdmesh::model::checkpoint::load(Path::new(MODEL)).unwrap();
    let n = m.z_s.size()[0];
    let flat = m.z_s.detach().view([n, -1]);
    let mean = flat.mean_dim(0, true, Kind::Float);
    let dev = (&flat - &mean).transpose(0, 1).to_kind(Kind::Double); // [numel, n]
                                                                     // The part of `code - mean` outside the deviations' span, relative.
    let off_span = |source: &CodeSource, index: usize| {
        let c = flow::shape_code(&m, source, 7, index)
            .unwrap()
            .view([1, -1]);
        let d = (&c - &mean).transpose(0, 1).to_kind(Kind::Double);
        let coef = dev.linalg_lstsq(&d, None::<f64>, "gelsd").0;
        let residual = &d - dev.matmul(&coef);
        residual.norm().double_value(&[]) / d.norm().double_value(&[])
    };
    let span = CodeSource::TrainingSpan { sigma: 1.0 };
    for i in 0..3 {
        let r = off_span(&span, i);
        assert!(r < 1e-4, "code {i}: {r} of it outside the span");
    }
    assert!(off_span(&CodeSource::TrainingStats { sigma: 1.0 }, 0) > 0.1);
    let code = |i| flow::shape_code(&m, &span, 7, i).unwrap();
    assert!(code(0).equal(&code(0)));
    assert!(!code(0).equal(&code(1)));
}
