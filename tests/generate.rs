//! The generation pipeline on a tiny fixture model: template stage and its
//! cache, the flow stage's correspondence, Jacobians, records and files.

use std::path::Path;

use crate::util::tiny_model;
use chdmesh::base::anatomy::{Diagnosis, Structure};
use chdmesh::generate::{self, flow, CodeSource, GenerateOptions, TemplateOptions};
use chdmesh::volume::per_structure::MeshingOptions;

fn options() -> TemplateOptions {
    TemplateOptions {
        coarse: 32,
        levels: 1,
        meshing: MeshingOptions {
            target_edge_mm: 4.0,
            ..MeshingOptions::default()
        },
        // The per-structure path; the conforming one: tests/conforming.rs.
        conforming: None,
    }
}

#[test]
fn template_stage_flow_stage_and_records() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model();
    let m = model.load();
    let fp = chdmesh::model::checkpoint::fingerprint(&model.dir).unwrap();
    assert_eq!(
        m.fingerprint, fp,
        "a loaded model carries its directory's fingerprint"
    );
    let cache = tmp.path().join("cache");
    let d: Diagnosis = "Normal".parse().unwrap();

    // Template stage: every structure, volumes that start with the surface.
    let t = generate::type_template(&m, &d, &options(), &cache).unwrap();
    assert!(!t.from_cache);
    assert_eq!(t.structures.len(), Structure::COUNT);
    for s in &t.structures {
        let v = s.volume.as_ref().unwrap();
        assert!(
            s.surface.is_closed() && s.surface.edge_manifold(),
            "{}",
            s.structure
        );
        assert_eq!(
            &v.vertices[..s.surface.vertices.len()],
            &s.surface.vertices[..]
        );
        assert!(!v.tets.is_empty());
    }
    // Cached: the same meshes, read back.
    let again = generate::type_template(&m, &d, &options(), &cache).unwrap();
    assert!(again.from_cache);
    for (a, b) in t.structures.iter().zip(&again.structures) {
        assert_eq!(a.surface.vertices, b.surface.vertices);
        assert_eq!(a.surface.triangles, b.surface.triangles);
        assert_eq!(
            a.volume.as_ref().unwrap().tets,
            b.volume.as_ref().unwrap().tets
        );
    }
    // A corrupt entry is not trusted: rebuilt, the same meshes, and cached again.
    std::fs::write(again.cache_dir.join("LV.vtu"), b"<VTKFile truncated").unwrap();
    let rebuilt = generate::type_template(&m, &d, &options(), &cache).unwrap();
    assert!(!rebuilt.from_cache, "a corrupt cache entry was read");
    assert_eq!(
        rebuilt.structures[0].surface.vertices,
        t.structures[0].surface.vertices
    );
    assert!(
        generate::type_template(&m, &d, &options(), &cache)
            .unwrap()
            .from_cache,
        "the rebuilt entry is cached"
    );
    // Another option is another cache entry.
    let mut coarser = options();
    coarser.meshing.target_edge_mm = 5.0;
    assert!(
        !generate::type_template(&m, &d, &coarser, &cache)
            .unwrap()
            .from_cache
    );

    // Flow stage: two codes, one connectivity; different positions.
    // Kept for the Python cross-checks (tests/python/test_generate.py).
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/generate-samples");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let opts = GenerateOptions {
        image: Some(chdmesh::synth::ImageMode::Ct),
        ..GenerateOptions::default()
    };
    let r0 = generate::generate_subject(&m, &t, &opts, 0, &out).unwrap();
    let r1 = generate::generate_subject(&m, &t, &opts, 1, &out).unwrap();
    let a0 = generate::push_template(
        &m,
        &t,
        &flow::shape_code(&m, &opts.code, 0, 0).unwrap(),
        &Default::default(),
    )
    .unwrap();
    let a1 = generate::push_template(
        &m,
        &t,
        &flow::shape_code(&m, &opts.code, 0, 1).unwrap(),
        &Default::default(),
    )
    .unwrap();
    for ((s0, s1), st) in a0.structures.iter().zip(&a1.structures).zip(&t.structures) {
        assert_eq!(s0.surface.triangles, st.surface.triangles);
        assert_eq!(s1.surface.triangles, st.surface.triangles);
        assert_eq!(
            s0.volume.as_ref().unwrap().tets,
            st.volume.as_ref().unwrap().tets
        );
        assert_ne!(
            s0.surface.vertices, s1.surface.vertices,
            "two codes, two shapes"
        );
        // The surface is the volume's first vertices, after the push too.
        let v0 = s0.volume.as_ref().unwrap();
        assert_eq!(
            &v0.vertices[..s0.surface.vertices.len()],
            &s0.surface.vertices[..]
        );
    }
    // Deterministic: the same code index gives the same vertices.
    let again0 = generate::push_template(
        &m,
        &t,
        &flow::shape_code(&m, &opts.code, 0, 0).unwrap(),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(
        again0.structures[0].surface.vertices,
        a0.structures[0].surface.vertices
    );

    // Records and files.
    for r in [&r0, &r1] {
        assert_eq!(r.structures.len(), Structure::COUNT);
        let dir = out.join(&r.subject);
        for f in &r.files {
            assert!(dir.join(f).is_file(), "{} missing", f);
        }
        for s in &r.structures {
            let j = s.jacobian.as_ref().unwrap();
            assert_eq!(j.tets, s.tets);
            assert!(j.min <= j.mean && j.mean <= j.max);
        }
        assert_eq!(
            r.inverted_tets,
            r.structures
                .iter()
                .map(|s| s.jacobian.as_ref().unwrap().inverted)
                .sum::<usize>()
        );
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("record.json")).unwrap()).unwrap();
        assert_eq!(json["subject"], r.subject);
        // The image-segmentation pair: the image on the label map's grid.
        use chdmesh::labelmap::nifti::read_header;
        let (img, lab) = (
            read_header(&dir.join("image.nii.gz")).unwrap(),
            read_header(&dir.join("labels.nii.gz")).unwrap(),
        );
        assert_eq!((img.dims, img.srow), (lab.dims, lab.srow));
        assert!(r.files.iter().any(|f| f == "image.nii.gz"));
        let a = r.image.as_ref().expect("the record says what was drawn");
        assert_eq!((a.seed, a.case.as_str()), (opts.seed, r.subject.as_str()));
    }
    assert!(!out.read_dir().unwrap().any(|e| e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with(".tmp")));

    // The identity code keeps a template vertex near itself only if the flow
    // is small; here just check that a training subject's code is usable.
    let code =
        flow::shape_code(&m, &CodeSource::Subject(m.config.subjects[0].clone()), 0, 0).unwrap();
    assert_eq!(code.size(), vec![1, 27, 4, 4, 4]);
    assert!(flow::shape_code(&m, &CodeSource::Subject("nobody".into()), 0, 0).is_err());
}

#[test]
fn jacobian_of_a_known_map() {
    use chdmesh::mesh::TetMesh;
    let tet = TetMesh {
        vertices: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ],
        tets: vec![[0, 1, 2, 3]],
        regions: vec![1],
    };
    // x -> diag(2, 3, 0.5) x has determinant 3; a mirror inverts.
    let scaled: Vec<[f64; 3]> = tet
        .vertices
        .iter()
        .map(|p| [2.0 * p[0], 3.0 * p[1], 0.5 * p[2]])
        .collect();
    let j = generate::jacobian_report(&tet, &scaled);
    assert!((j.min - 3.0).abs() < 1e-12 && j.inverted == 0);
    let mirrored: Vec<[f64; 3]> = tet.vertices.iter().map(|p| [-p[0], p[1], p[2]]).collect();
    let j = generate::jacobian_report(&tet, &mirrored);
    assert_eq!(j.inverted, 1);
    assert!((j.min + 1.0).abs() < 1e-12);
}

#[test]
fn fitting_is_deterministic_and_codes_round_trip() {
    use chdmesh::model::fit::{self, FitOptions, ReduceOnPlateau};
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model();
    let m = model.load();
    let map = chdmesh::labelmap::nifti::read_label_map(
        &model
            .cohort
            .join("labels")
            .join(format!("{}.nii.gz", m.config.subjects[0])),
        chdmesh::base::anatomy::LabelConvention::ImageChd,
    )
    .unwrap();
    let samples = chdmesh::model::samples::prepare(&map);
    let d: Diagnosis = m.config.diagnoses[0].parse().unwrap();
    let opts = FitOptions {
        iterations: 40,
        points: 1024,
        code_res: 8,
        ..FitOptions::default()
    };
    let a = fit::fit(&m, &samples, &d, &opts).unwrap();
    let b = fit::fit(&m, &samples, &d, &opts).unwrap();
    assert_eq!(a.losses, b.losses, "same seed, same fit");
    assert_eq!(a.z_s.size(), vec![1, 27, 8, 8, 8]);
    assert!(a.z_s.equal(&b.z_s) && a.z_ds.equal(&b.z_ds));
    let other = fit::fit(
        &m,
        &samples,
        &d,
        &FitOptions {
            seed: 1,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_ne!(a.losses, other.losses);
    assert!(a.losses.iter().all(|l| l.is_finite()));
    let first: f64 = a.losses[..5].iter().sum();
    let last: f64 = a.losses[35..].iter().sum();
    assert!(last < first, "fitting lowers the loss: {first} -> {last}");
    // Codes round trip, and a fitted (8^3) code drives the flow stage.
    let f = tmp.path().join("codes.safetensors");
    fit::save_codes(&f, &a.z_s, &a.z_ds).unwrap();
    let (zs, zds) = fit::load_codes(&f, 27).unwrap();
    assert!(zs.equal(&a.z_s) && zds.equal(&a.z_ds));
    let code = flow::shape_code(&m, &CodeSource::File(f.clone()), 0, 0).unwrap();
    assert!(code.equal(&a.z_s));
    std::fs::write(&f, b"not a safetensors file").unwrap();
    let e = fit::load_codes(&f, 27).unwrap_err().to_string();
    assert!(e.contains("codes.safetensors"), "{e}");
    // The reconstruction is a label map on the subject's grid.
    let (_, rec) = fit::reconstruct_label_maps(&m, &d, &a.z_s, &a.z_ds, map.dims, map.affine);
    assert_eq!(rec.dims, map.dims);
    assert!(rec.data.iter().any(|&l| l > 0));
    // ReduceLROnPlateau: patience 2, factor 0.5.
    let mut p = ReduceOnPlateau::new(1.0, 0.5, 2);
    let lrs: Vec<f64> = [5.0, 4.0, 4.0, 4.0, 4.0, 3.0, 3.0, 3.0, 3.0]
        .iter()
        .map(|&l| p.step(l))
        .collect();
    assert_eq!(lrs, vec![1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.25]);
    // A bad option is an error, not a panic.
    assert!(fit::fit(
        &m,
        &samples,
        &d,
        &FitOptions {
            iterations: 0,
            ..opts
        }
    )
    .is_err());
}

#[test]
fn dice_and_subsampling() {
    use chdmesh::model::eval::{dice, subsample};
    // Truth: 4 LV, 2 RV; prediction: 3 of the LV right, one LV called RV, RV right, one extra Myo.
    let truth = [1, 1, 1, 1, 2, 2, 0, 0];
    let pred = [1, 1, 1, 2, 2, 2, 5, 0];
    let d = dice(&truth, &pred);
    assert!((d[0] - 2.0 * 3.0 / 7.0).abs() < 1e-12); // LV: 2*3/(4+3)
    assert!((d[1] - 2.0 * 2.0 / 5.0).abs() < 1e-12); // RV: 2*2/(2+3)
    assert_eq!(d[2], 1.0); // LA absent from both
    assert_eq!(d[4], 0.0); // Myo only predicted
    assert!((d[7] - 2.0 * 6.0 / 13.0).abs() < 1e-12); // WH: 2*6/(6+7)
    let mut map = chdmesh::labelmap::LabelMap::isotropic([5, 4, 3], 1.5, [1.0, 2.0, 3.0]);
    for (v, l) in map.data.iter_mut().enumerate() {
        *l = (v % 8) as u8;
    }
    let s = subsample(&map, 2);
    assert_eq!(s.dims, [3, 2, 2]);
    assert_eq!(s.data[s.index(1, 1, 1)], map.data[map.index(2, 2, 2)]);
    assert_eq!(s.world([1.0, 1.0, 1.0]), map.world([2.0, 2.0, 2.0]));
}

#[test]
fn vsd_analysis_finds_hits_and_misses() {
    use chdmesh::labelmap::LabelMap;
    use chdmesh::model::eval::{vsd_analysis, vsd_region};
    // An 8 x 8 x 8 grid of 2 mm voxels: LV at x < 4, RV at x >= 5, septum
    // (Myo) at x = 4 except a 2 x 2 hole (a VSD of 4 x 4 mm = 16 mm^2 of
    // LV|RV faces... the hole voxels are LV, so the faces sit at x = 4|5).
    let build = |hole: bool, shift: usize| {
        let mut m = LabelMap::isotropic([8, 8, 8], 2.0, [0.0; 3]);
        for k in 0..8 {
            for j in 0..8 {
                for i in 0..8 {
                    let v = m.index(i, j, k);
                    m.data[v] = if i < 4 {
                        1
                    } else if i == 4 {
                        5
                    } else {
                        2
                    };
                    if hole && i == 4 && (3 + shift..5 + shift).contains(&j) && (3..5).contains(&k)
                    {
                        m.data[v] = 1;
                    }
                }
            }
        }
        m
    };
    let truth = build(true, 0);
    let region = vsd_region(&truth);
    // Contact voxels: the 4 hole voxels (x=4) and the 4 RV voxels behind them (x=5),
    // grown by one voxel: x 3..=6, j 2..=5, k 2..=5 = 4 x 4 x 4.
    assert_eq!(region.iter().filter(|&&r| r).count(), 64);
    let same = vsd_analysis(&truth, &truth);
    assert_eq!(same.dice, 1.0);
    assert!(
        (same.truth_contact_mm2 - 16.0).abs() < 1e-9,
        "{}",
        same.truth_contact_mm2
    );
    assert!(!same.missed);
    // Shifted by one voxel: overlapping regions, Dice between 0 and 1, not missed.
    let shifted = vsd_analysis(&truth, &build(true, 1));
    assert!(shifted.dice > 0.5 && shifted.dice < 1.0, "{}", shifted.dice);
    assert!(!shifted.missed);
    // Closed septum: missed, Dice 0.
    let closed = vsd_analysis(&truth, &build(false, 0));
    assert_eq!(
        (closed.dice, closed.contact_mm2, closed.missed),
        (0.0, 0.0, true)
    );
}

/// An evaluation stopped midway continues from its `.partial` rows: a row
/// kept there (marked here) is taken, not scored again; a torn last line is
/// scored again; the final files replace it. A foreign file of that name is
/// refused, not replaced.
#[test]
fn an_interrupted_evaluation_continues_from_its_rows() {
    use chdmesh::labelmap::dataset::Split;
    use chdmesh::model::compare::{self, EvalSettings};
    use chdmesh::model::eval::{EvalSets, SubjectSet};
    use chdmesh::model::fit::FitOptions;
    let model = tiny_model();
    let s = EvalSettings {
        data: model.cohort.clone(),
        split: Split::Train,
        grid_step: 2,
        fit: FitOptions {
            iterations: 3,
            points: 256,
            ..FitOptions::default()
        },
        max_subjects: Some(2),
        sets: EvalSets::Both,
        largest_component: false,
        workers: 1,
    };
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let partial = compare::partial_path(&json);
    let evaluate = || {
        let _rng = crate::util::torch_rng();
        compare::evaluate_model(&model.dir, &s, Some(&json))
    };
    let full = evaluate().unwrap();
    // Not written yet: the run's rows are all in the partial file.
    let text = std::fs::read_to_string(&partial).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1 + full.rows.len(), "{text}");
    // Mark the first row, tear the last.
    let mut first: serde_json::Value = serde_json::from_str(lines[1]).unwrap();
    first["with_correction"][0] = serde_json::json!(0.125);
    let last = lines[lines.len() - 1];
    let mut kept = vec![lines[0].to_string(), first.to_string()];
    kept.extend(lines[2..lines.len() - 1].iter().map(|l| l.to_string()));
    kept.push(last[..last.len() / 2].to_string());
    std::fs::write(&partial, kept.join("\n") + "\n").unwrap();
    let again = evaluate().unwrap();
    assert_eq!(again.rows.len(), full.rows.len());
    assert_eq!(
        again.rows[0].with_correction[0], 0.125,
        "the kept row is taken"
    );
    let (a, b) = (again.rows.last().unwrap(), full.rows.last().unwrap());
    assert_eq!(
        (&a.subject, a.with_correction),
        (&b.subject, b.with_correction)
    );
    assert!(again.rows.iter().any(|r| r.set == SubjectSet::Unseen));
    compare::write_eval(&json, &again).unwrap();
    assert!(json.is_file() && !partial.exists());
    // A file of that name that is not an evaluation in progress.
    std::fs::write(&partial, "notes of mine\n").unwrap();
    let e = evaluate().err().expect("refused").to_string();
    assert!(
        e.contains("eval.json.partial") && e.contains("not an evaluation"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(&partial).unwrap(),
        "notes of mine\n"
    );
    // Nor is one that is not text.
    std::fs::write(&partial, [0xff, 0xfe, 0x00]).unwrap();
    let e = evaluate().err().expect("refused").to_string();
    assert!(e.contains("not an evaluation"), "{e}");
    assert_eq!(std::fs::read(&partial).unwrap(), [0xff, 0xfe, 0x00]);
}

#[test]
fn evaluation_reports_seen_and_unseen_dice() {
    use chdmesh::labelmap::dataset::Split;
    use chdmesh::model::eval::{self, EvalOptions, SubjectSet};
    use chdmesh::model::fit::FitOptions;
    let model = tiny_model();
    let m = model.load();
    // The 14-subject fixture cohort has no test split (one subject per
    // type); fitting its training subjects exercises the same path.
    let opts = EvalOptions {
        split: Split::Train,
        fit: FitOptions {
            iterations: 5,
            points: 512,
            ..FitOptions::default()
        },
        grid_step: 2,
        max_subjects: Some(2),
        sets: eval::EvalSets::Both,
        largest_component: false,
        workers: 1,
    };
    let rows = eval::evaluate(&m, &model.cohort, &opts, &|_| {}).unwrap();
    assert_eq!(rows.iter().filter(|r| r.set == SubjectSet::Seen).count(), 2);
    // Two workers fit the same subjects to the same figures, in the same
    // order (each worker loads the model, which draws from torch's RNG:
    // held here so that no other test's draws move).
    let parallel = {
        let _rng = crate::util::torch_rng();
        let two = EvalOptions {
            sets: eval::EvalSets::Unseen,
            workers: 2,
            ..opts.clone()
        };
        eval::evaluate(&m, &model.cohort, &two, &|_| {}).unwrap()
    };
    let unseen: Vec<_> = rows
        .iter()
        .filter(|r| r.set == SubjectSet::Unseen)
        .collect();
    assert_eq!(parallel.len(), unseen.len());
    for (a, b) in parallel.iter().zip(&unseen) {
        assert_eq!(
            (
                &a.subject,
                a.with_correction,
                a.without_correction,
                &a.diagnosed
            ),
            (
                &b.subject,
                b.with_correction,
                b.without_correction,
                &b.diagnosed
            )
        );
    }
    assert!(rows.iter().any(|r| r.set == SubjectSet::Unseen));
    for r in &rows {
        assert!(
            r.with_correction
                .iter()
                .chain(&r.without_correction)
                .all(|d| (0.0..=1.0).contains(d)),
            "{r:?}"
        );
    }
    let s = eval::summary(&rows);
    let wh = &s["seen"]["WH"];
    let mean = rows
        .iter()
        .filter(|r| r.set == SubjectSet::Seen)
        .map(|r| r.with_correction[7])
        .sum::<f64>()
        / 2.0;
    assert!((wh["mean"].as_f64().unwrap() - mean).abs() < 1e-12);
    assert!(s["unseen"]["LV"]["std"].as_f64().unwrap() >= 0.0);
    for r in &rows {
        assert_eq!(
            r.vsd.is_some(),
            r.diagnosis.has(chdmesh::base::anatomy::Defect::VSD),
            "{r:?}"
        );
    }
    let n_vsd = rows
        .iter()
        .filter(|r| r.set == SubjectSet::Unseen && r.vsd.is_some())
        .count();
    if n_vsd > 0 {
        assert_eq!(s["vsd"]["unseen"]["n"].as_u64().unwrap() as usize, n_vsd);
    }
    // Diagnosis consistency: the truth's diagnosis at the evaluation grid,
    // recomputed here, and the counts of the summary.
    for r in rows.iter().filter(|r| r.set == SubjectSet::Seen) {
        let truth = chdmesh::labelmap::nifti::read_label_map(
            &model
                .cohort
                .join("labels")
                .join(format!("{}.nii.gz", r.subject)),
            chdmesh::base::anatomy::LabelConvention::ImageChd,
        )
        .unwrap();
        let at_grid = eval::subsample(&truth, 2);
        assert_eq!(r.truth_diagnosed, chdmesh::diagnose::read_heart(&at_grid));
    }
    let c = eval::Consistency::of(&rows, SubjectSet::Seen);
    let direct = rows
        .iter()
        .filter(|r| r.set == SubjectSet::Seen && r.diagnosed[0].is(&r.diagnosis))
        .count();
    assert_eq!((c.n, c.with_correction), (2, direct));
    assert_eq!(
        s["diagnosis"]["seen"]["consistent"].as_u64().unwrap() as usize,
        direct
    );
    let md = eval::markdown(&rows);
    assert!(
        md.contains("| WH |") && md.contains("seen (n=2)") && md.contains("VSD analysis"),
        "{md}"
    );
    assert!(md.contains("Diagnosis consistency"), "{md}");
    // A split without subjects is an error naming it and the table; an
    // unknown split name does not parse.
    let bad = EvalOptions {
        split: Split::Test,
        ..opts.clone()
    };
    let e = eval::evaluate(&m, &model.cohort, &bad, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("'test'") && e.contains("diagnosis.csv"), "{e}");
    let e = "nosuchsplit".parse::<Split>().unwrap_err().to_string();
    assert!(e.contains("nosuchsplit"), "{e}");
    // --largest-component scores each structure's largest component: the
    // same Dice as filtering the reconstruction by hand.
    let lcc = EvalOptions {
        sets: eval::EvalSets::Seen,
        max_subjects: Some(1),
        largest_component: true,
        ..opts.clone()
    };
    let row = &eval::evaluate(&m, &model.cohort, &lcc, &|_| {}).unwrap()[0];
    let truth = chdmesh::labelmap::nifti::read_label_map(
        &model
            .cohort
            .join("labels")
            .join(format!("{}.nii.gz", row.subject)),
        chdmesh::base::anatomy::LabelConvention::ImageChd,
    )
    .unwrap();
    let grid = eval::subsample(&truth, 2);
    let d = row.diagnosis;
    let (_, mut s1) = chdmesh::model::fit::reconstruct_label_maps(
        &m,
        &d,
        &m.z_s.get(0).unsqueeze(0),
        &m.z_ds.get(0).unsqueeze(0),
        grid.dims,
        grid.affine,
    );
    chdmesh::diagnose::keep_largest_components(&mut s1);
    assert_eq!(row.with_correction, eval::dice(&grid.data, &s1.data));
    // One set alone: the same rows of that set, none of the other.
    for (sets, set) in [
        (eval::EvalSets::Seen, SubjectSet::Seen),
        (eval::EvalSets::Unseen, SubjectSet::Unseen),
    ] {
        let only = eval::evaluate(
            &m,
            &model.cohort,
            &EvalOptions {
                sets,
                ..opts.clone()
            },
            &|_| {},
        )
        .unwrap();
        let expect: Vec<_> = rows.iter().filter(|r| r.set == set).collect();
        assert_eq!(only.len(), expect.len());
        for (a, b) in only.iter().zip(expect) {
            assert_eq!(
                (a.set, &a.subject, a.with_correction),
                (set, &b.subject, b.with_correction)
            );
        }
    }
}

/// A reconstruction row with only the diagnoses set (Dice are not read).
fn diagnosed_row(
    set: &str,
    diagnosis: &str,
    reconstruction: &str,
) -> chdmesh::model::eval::SubjectDice {
    use chdmesh::model::eval::SubjectSet;
    chdmesh::model::eval::SubjectDice {
        subject: format!("s-{diagnosis}-{reconstruction}"),
        diagnosis: diagnosis.parse().unwrap(),
        set: if set == "seen" {
            SubjectSet::Seen
        } else {
            SubjectSet::Unseen
        },
        with_correction: [0.0; Structure::COUNT + 1],
        without_correction: [0.0; Structure::COUNT + 1],
        vsd: None,
        diagnosed: [
            reconstruction.parse().unwrap(),
            chdmesh::base::anatomy::Reading::Heart(Diagnosis::NORMAL),
        ],
        truth_diagnosed: diagnosis.parse().unwrap(),
        seconds: 0.0,
    }
}

#[test]
fn defect_tallies_count_the_defects_a_reconstruction_keeps_loses_and_adds() {
    use chdmesh::base::anatomy::Defect;
    use chdmesh::model::eval::{self, SubjectSet};
    let rows = vec![
        diagnosed_row("unseen", "VSD+PuA", "VSD"), // PuA reconnected
        diagnosed_row("unseen", "VSD+PuA", "VSD+PuA"), // kept
        diagnosed_row("unseen", "Normal", "ASD"),  // an ASD added
        diagnosed_row("unseen", "ASD+VSD", "ASD+VSD+ToF"), // ToF added
        diagnosed_row("seen", "VSD", "Normal"),    // other set: not counted
    ];
    let t = eval::defect_tallies(&rows, SubjectSet::Unseen);
    let get = |d: Defect| *t.iter().find(|t| t.defect == d).unwrap();
    assert_eq!(t.len(), Defect::COUNT);
    let pua = get(Defect::PuA);
    assert_eq!((pua.present, pua.kept, pua.absent, pua.added), (2, 1, 2, 0));
    let vsd = get(Defect::VSD);
    assert_eq!((vsd.present, vsd.kept, vsd.absent, vsd.added), (3, 3, 1, 0));
    let asd = get(Defect::ASD);
    assert_eq!((asd.present, asd.kept, asd.absent, asd.added), (1, 1, 3, 1));
    assert_eq!(get(Defect::ToF).added, 1);
    let seen = eval::defect_tallies(&rows, SubjectSet::Seen);
    assert_eq!(
        seen.iter()
            .find(|t| t.defect == Defect::VSD)
            .map(|t| (t.present, t.kept)),
        Some((1, 0))
    );
    // Rows read back from an eval JSON: the diagnoses as type strings; one
    // that does not parse is an error naming it.
    let json = serde_json::to_value(&rows[0]).unwrap();
    assert_eq!(json["diagnosed"][0], "VSD");
    let back: eval::SubjectDice = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(back.diagnosed, rows[0].diagnosed);
    let mut bad = json;
    bad["diagnosed"][0] = "VSD+XYZ".into();
    let e = serde_json::from_value::<eval::SubjectDice>(bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("XYZ"), "{e}");
}

/// A 3-iteration, 512-point fit of `map` (Normal, similarity placement)
/// into `dir`, and the reconstruction it wrote.
fn quick_fit(
    model: &chdmesh::model::checkpoint::LoadedModel,
    map: &chdmesh::labelmap::LabelMap,
    dir: &std::path::Path,
) -> (chdmesh::model::fit::FolderFit, chdmesh::labelmap::LabelMap) {
    use chdmesh::base::anatomy::LabelConvention;
    use chdmesh::labelmap::nifti;
    use chdmesh::model::fit;
    let opts = fit::FitOptions {
        iterations: 3,
        points: 512,
        ..Default::default()
    };
    let f = fit::fit_to_folder(
        model,
        map,
        &Diagnosis::NORMAL,
        &opts,
        fit::Placement::Similarity,
        dir,
        &|_| {},
    )
    .unwrap();
    let recon =
        nifti::read_label_map(&dir.join(fit::FOLDER_FILES[2]), LabelConvention::ImageChd).unwrap();
    (f, recon)
}

/// With the similarity placement (the default), `fit` scales a map to the
/// volume of the model's type template before it resamples and centres it,
/// so the same anatomy at a third of its size (a child's heart, every voxel
/// 0.3 times as large) or three times it is fitted as the original: the
/// size factors go as the inverse sizes, the losses agree, each
/// reconstruction is written on its own map's grid with the same Dice
/// against it (within 0.02), and `placement.json` records the similarity
/// that takes the map's foreground centre to the cube's centre. A tenth of
/// the size is beyond the placement's bounds: an error that says so.
#[test]
fn fitting_does_not_depend_on_the_hearts_size() {
    use chdmesh::model::{checkpoint, eval, fit};
    let tiny = tiny_model();
    let model = checkpoint::load(&tiny.dir).unwrap();
    let map = chdmesh::labelmap::dataset::CohortDir::new(&tiny.cohort)
        .read_subject("phantom_0002")
        .unwrap();
    let sized = |k: f64| {
        let mut m = map.clone();
        for r in 0..3 {
            for c in 0..4 {
                m.affine[(r, c)] *= k;
            }
        }
        m
    };
    let tmp = tempfile::tempdir().unwrap();
    let mut fits = Vec::new();
    for k in [1.0, 0.3, 3.0] {
        let m = sized(k);
        let dir = tmp.path().join(format!("x{k}"));
        let (f, recon) = quick_fit(&model, &m, &dir);
        // NIfTI holds the affine in f32.
        let off = (recon.affine - m.affine).abs().max();
        let tol = 1e-6 * m.affine.abs().max();
        assert!(off < tol, "written on the input's own grid (off by {off})");
        let dice = eval::dice(&m.data, &recon.data)[eval::WHOLE_HEART];
        let record: fit::PlacementRecord =
            serde_json::from_slice(&std::fs::read(dir.join(fit::PLACEMENT_FILE)).unwrap()).unwrap();
        assert_eq!(record, f.placement);
        let (lo, hi) = chdmesh::labelmap::dataset::foreground_box(&m).unwrap();
        let centre = record.to_model(std::array::from_fn(|a| 0.5 * (lo[a] + hi[a])));
        for a in 0..3 {
            assert!((centre[a] - model.config.mapping.center_mm[a]).abs() < 1e-6);
        }
        eprintln!(
            "x{k}: scale {:.4}, whole-heart Dice {dice:.4}",
            record.scale
        );
        fits.push((k, record.scale, f.result.losses, dice));
    }
    for (k, scale, losses, dice) in &fits[1..] {
        let (_, scale0, losses0, dice0) = &fits[0];
        assert!(
            (scale * k / scale0 - 1.0).abs() < 1e-9,
            "x{k}: scale {scale} against {scale0}"
        );
        for (a, b) in losses0.iter().zip(losses) {
            assert!(
                (a - b).abs() <= 1e-3 * a.abs(),
                "x{k}: losses {losses0:?} and {losses:?}"
            );
        }
        assert!(
            (dice - dice0).abs() <= 0.02,
            "x{k}: Dice {dice} against {dice0}"
        );
    }
    let e = chdmesh::model::fit::fit_to_folder(
        &model,
        &sized(0.02),
        &Diagnosis::NORMAL,
        &fit::FitOptions::default(),
        fit::Placement::Similarity,
        &tmp.path().join("tiny"),
        &|_| {},
    )
    .err()
    .expect("a heart 50 times too small is refused");
    match e {
        chdmesh::Error::ScaleOutOfReach { needed, range, .. } => {
            let expected = fits[0].1 / 0.02;
            assert!(
                (needed / expected - 1.0).abs() < 1e-9 && needed > range.1,
                "{needed} {range:?}"
            )
        }
        other => panic!("expected ScaleOutOfReach, got {other}"),
    }
    assert!(!tmp.path().join("tiny").exists());
}

/// `fit` centres a map's foreground on the model's cube, so a map in
/// scanner coordinates far from the cube (the real CT lies 95 mm below the
/// shipped cube's centre) is fitted exactly as the same map in place: the
/// same codes, the same labels, each written on its own grid.
#[test]
fn fitting_does_not_depend_on_where_the_scanner_put_the_heart() {
    use chdmesh::model::{checkpoint, fit};
    let tiny = tiny_model();
    let model = checkpoint::load(&tiny.dir).unwrap();
    let map = chdmesh::labelmap::dataset::CohortDir::new(&tiny.cohort)
        .read_subject("phantom_0001")
        .unwrap();
    let centred = fit::centred_on_cube(&map, &model.config.mapping);
    let (lo, hi) = chdmesh::labelmap::dataset::foreground_box(&centred).unwrap();
    for a in 0..3 {
        let centre = 0.5 * (lo[a] + hi[a]);
        assert!((centre - model.config.mapping.center_mm[a]).abs() < 1e-9);
    }
    let mut far = map.clone();
    far.affine[(2, 3)] -= 120.0;
    let tmp = tempfile::tempdir().unwrap();
    let mut out = Vec::new();
    for (name, m) in [("here", &map), ("far", &far)] {
        let (f, recon) = quick_fit(&model, m, &tmp.path().join(name));
        let r = f.result;
        assert_eq!(recon.affine, m.affine, "written on the input's own grid");
        out.push((r.losses, recon.data));
    }
    assert_eq!(out[0], out[1]);
}

/// A subject made from a fit's codes is written in the fitted map's frame:
/// its label map on the map's grid, every vertex the model-frame subject's
/// taken back by the fit's placement (`p_map = (p_model - t) / s`), its
/// volumes in the map's millimetres; `--model-frame` (placement `None`)
/// keeps the model's. The map is the phantom shrunk to 0.6 and moved 130 mm
/// away, as a child's scan would put it.
#[test]
fn a_fitted_subject_is_written_in_the_fitted_maps_frame() {
    use chdmesh::base::anatomy::LabelConvention;
    use chdmesh::labelmap::{nifti, resample};
    use chdmesh::model::{eval, fit};
    let tmp = tempfile::tempdir().unwrap();
    let model = tiny_model();
    let m = model.load();
    let mut map = chdmesh::labelmap::dataset::CohortDir::new(&model.cohort)
        .read_subject("phantom_0003")
        .unwrap();
    for r in 0..3 {
        for c in 0..4 {
            map.affine[(r, c)] *= 0.6;
        }
    }
    map.affine[(0, 3)] -= 40.0;
    map.affine[(2, 3)] -= 120.0;
    let (fitted, _) = quick_fit(&m, &map, &tmp.path().join("fit"));
    let codes = CodeSource::File(tmp.path().join("fit").join(fit::FOLDER_FILES[0]));
    let placement = codes
        .placement(false)
        .unwrap()
        .expect("a fit's codes have a placement");
    assert_eq!(placement, fitted.placement);
    assert_eq!(
        codes.placement(true).unwrap(),
        None,
        "the model's frame on request"
    );

    let d = Diagnosis::NORMAL;
    let t = generate::type_template(&m, &d, &options(), &tmp.path().join("cache")).unwrap();
    let mut made = Vec::new();
    for (name, placement) in [("model", None), ("patient", Some(placement))] {
        let opts = GenerateOptions {
            code: codes.clone(),
            placement,
            ..GenerateOptions::default()
        };
        let out = tmp.path().join(name);
        let record = generate::generate_subject(&m, &t, &opts, 0, &out).unwrap();
        assert_eq!(record.placement, placement);
        let dir = out.join(&record.subject);
        let labels =
            nifti::read_label_map(&dir.join("labels.nii.gz"), LabelConvention::ImageChd).unwrap();
        let lv = chdmesh::mesh::io::read_surface(&dir.join("LV.vtp"), LabelConvention::ImageChd)
            .unwrap();
        made.push((record, labels, lv));
    }
    let (model_frame, patient) = (&made[0], &made[1]);
    // On the map's grid (NIfTI keeps the affine in f32).
    assert_eq!(patient.1.dims, map.dims);
    assert!((patient.1.affine - map.affine).abs().max() < 1e-4);
    // Every vertex taken back by the placement.
    let s = placement.scale;
    for (a, b) in model_frame.2.vertices.iter().zip(&patient.2.vertices) {
        let back = placement.to_map(*a);
        for k in 0..3 {
            // The VTK files hold f32 coordinates.
            assert!(
                (back[k] - b[k]).abs() < 1e-4 * (1.0 + b[k].abs()),
                "{a:?} -> {back:?}, written {b:?}"
            );
        }
    }
    for (a, b) in model_frame.0.structures.iter().zip(&patient.0.structures) {
        let ratio = b.volume_ml / a.volume_ml;
        assert!(
            (ratio * s.powi(3) - 1.0).abs() < 1e-3,
            "{}: volume ratio {ratio}, scale {s}",
            a.name
        );
    }
    // Against the map where it lies: the model-frame subject misses it.
    let dice = |labels: &chdmesh::labelmap::LabelMap| {
        let on_map = resample::resample_to_grid(labels, map.dims, map.affine);
        eval::dice(&map.data, &on_map.data)[eval::WHOLE_HEART]
    };
    let (d_model, d_patient) = (dice(&model_frame.1), dice(&patient.1));
    eprintln!(
        "whole-heart Dice against the map: model frame {d_model:.3}, patient frame {d_patient:.3}"
    );
    assert!(d_model < 0.05 && d_patient > 0.3, "{d_model} {d_patient}");
}
