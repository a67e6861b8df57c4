//! The phantom cohort against the topology checker: ground truth recovered,
//! contacts that follow defect size, determinism, and pictures.

use chdmesh::base::anatomy::{Defect, Diagnosis, Structure};
use chdmesh::base::rng::phantom_rng;
use chdmesh::diagnose::{analyse, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::dataset::Split;
use chdmesh::phantom::heart::{check_phantom_type, ConnectorKind, HeartParams};
use chdmesh::phantom::{self, build_label_map, generate_subject, CohortOptions, SubjectPlan};

/// Every binary type the phantom can build (the 14 ImageCHD combinations among them).
fn buildable_types() -> Vec<Diagnosis> {
    (0u32..64)
        .map(|bits| {
            let mut v = [0.0f32; 6];
            for (i, x) in v.iter_mut().enumerate() {
                *x = ((bits >> i) & 1) as f32;
            }
            Diagnosis(v)
        })
        .filter(|d| check_phantom_type(d).is_ok())
        .collect()
}

fn coarse() -> CohortOptions {
    CohortOptions {
        n: 1,
        types: vec![],
        seed: 0,
        size: 80,
        spacing_mm: 2.0,
        image: None,
        ..CohortOptions::ellipsoid()
    }
}

#[test]
fn diagnose_recovers_the_ground_truth_for_300_seeds_of_every_type() {
    check_300_seeds(coarse());
}

/// The same at the default grid (128^3, 1.25 mm), where the bulk rule of
/// contacts is active, with the margins of the share and core rules.
#[test]
fn diagnose_recovers_the_ground_truth_for_300_seeds_at_the_default_grid() {
    check_300_seeds(CohortOptions::ellipsoid());
}

/// The default style (the real CT heart, deformed, with its defects cut
/// into it): 300 seeds over every buildable type at the default grid.
#[test]
fn real_style_diagnose_recovers_the_ground_truth_for_300_seeds_of_every_type() {
    assert_eq!(CohortOptions::default().style, phantom::PhantomStyle::Real);
    check_300_seeds(CohortOptions::default());
}

/// The population variation with half the subjects in a clinical label
/// style: every buildable type, two seeds each, reads exactly.
#[test]
fn population_variation_and_clinical_labels_keep_every_buildable_type_exact() {
    use chdmesh::phantom::real::{ShapeOptions, Variation};
    use rayon::prelude::*;
    let types = buildable_types();
    let grid = CohortOptions {
        shape: ShapeOptions {
            variation: Variation::Population,
            clinical_labels: 0.5,
            ..ShapeOptions::default()
        },
        ..CohortOptions::default()
    };
    let failures: Vec<String> = (0..2 * types.len() as u64)
        .into_par_iter()
        .filter_map(|seed| {
            let (d, map) = subject_of_seed(&types, seed, &grid);
            let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
            (!r.is(&d)).then(|| format!("seed {seed} {d}: diagnosed {}", r.diagnosis_text()))
        })
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The subject of seed `seed` on `grid`: a type of `types` in turn.
fn subject_of_seed(
    types: &[Diagnosis],
    seed: u64,
    grid: &CohortOptions,
) -> (Diagnosis, chdmesh::labelmap::LabelMap) {
    let d = types[seed as usize % types.len()];
    let plan = SubjectPlan {
        name: format!("s{seed}"),
        index: 0,
        diagnosis: d,
        split: Split::Train,
    };
    let opts = CohortOptions {
        seed,
        ..grid.clone()
    };
    (d, generate_subject(&plan, &opts).unwrap().1)
}

fn check_300_seeds(grid: CohortOptions) {
    use rayon::prelude::*;
    use std::sync::Mutex;
    let types = buildable_types();
    for (t, _) in phantom::IMAGECHD_COMPOSITION {
        assert!(types.contains(&t.parse().unwrap()), "{t} cannot be built");
    }
    assert!(types.len() > 14, "only {} buildable types", types.len());
    let margins = Mutex::new(Margins::default());
    let failures: Vec<String> = (0..300u64)
        .into_par_iter()
        .filter_map(|seed| {
            let (d, map) = subject_of_seed(&types, seed, &grid);
            let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
            margins.lock().unwrap().add(&r);
            let mut bad = Vec::new();
            if !r.is(&d) {
                bad.push(format!("diagnosed {}", r.diagnosis_text()));
            }
            for s in Structure::ALL {
                if r.components[s.name()].count != 1 {
                    bad.push(format!(
                        "{} has {} components",
                        s,
                        r.components[s.name()].count
                    ));
                }
            }
            (!bad.is_empty()).then(|| format!("seed {seed} {d}: {}", bad.join(", ")))
        })
        .collect();
    eprintln!("{:?}: {:?}", grid.size, margins.lock().unwrap());
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// How far the phantoms' contacts are from the rules' thresholds.
#[derive(Debug)]
struct Margins {
    /// Smallest share of an artery's origin; largest share of a ventricle
    /// with a counted contact that is not an origin.
    min_origin_share: f64,
    max_other_share: f64,
    /// Smallest core area (mm^2) of a counted septal defect.
    min_defect_core_mm2: f64,
}

impl Default for Margins {
    fn default() -> Self {
        Margins {
            min_origin_share: 1.0,
            max_other_share: 0.0,
            min_defect_core_mm2: f64::INFINITY,
        }
    }
}

impl Margins {
    fn add(&mut self, r: &chdmesh::diagnose::TopologyReport) {
        for a in [&r.why.aorta, &r.why.pulmonary] {
            for (v, p, share) in [
                (Structure::LV, a.lv, a.lv_share),
                (Structure::RV, a.rv, a.rv_share),
            ] {
                if a.from.contains(&v) {
                    self.min_origin_share = self.min_origin_share.min(share);
                } else if p.contact_mm2 > 0.0 {
                    self.max_other_share = self.max_other_share.max(share);
                }
            }
        }
        for p in [r.why.vsd, r.why.asd].iter().filter(|p| p.counts) {
            self.min_defect_core_mm2 = self.min_defect_core_mm2.min(p.core_mm2);
        }
    }
}

/// Contact area between two structures for a heart with one defect resized.
fn contact_for_radius(
    d: &str,
    kind: ConnectorKind,
    radius: f64,
    pair: (Structure, Structure),
) -> f64 {
    let d: Diagnosis = d.parse().unwrap();
    let mut params = HeartParams::sample(&d, &mut phantom_rng(7, 0)).unwrap();
    params.scale = 1.0;
    assert!(params.set_defect_radius(kind, radius));
    let opts = CohortOptions {
        size: 128,
        spacing_mm: 1.25,
        ..coarse()
    };
    let map = build_label_map(&params, &opts).unwrap();
    let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
    r.contact_mm2[pair.0.name()][pair.1.name()]
}

#[test]
fn contact_area_grows_with_the_defect_size() {
    use Structure::*;
    for (d, kind, pair) in [
        ("VSD", ConnectorKind::VentricularSeptalDefect, (LV, RV)),
        ("ASD", ConnectorKind::AtrialSeptalDefect, (LA, RA)),
    ] {
        let areas: Vec<f64> = [3.0, 5.0, 7.0, 9.0]
            .iter()
            .map(|&r| contact_for_radius(d, kind, r, pair))
            .collect();
        for w in areas.windows(2) {
            assert!(
                w[1] > w[0] * 1.3,
                "{d}: contact areas {areas:?} do not grow with the radius"
            );
        }
        // A disc of radius r has area pi r^2. Counting voxel faces on an
        // oblique, curved septum over-estimates it by up to sqrt(3) and the
        // oblique cut of the cylinder adds more, hence the wide bounds.
        let disc = std::f64::consts::PI * 49.0;
        let ratio = areas[2] / disc;
        assert!(
            (0.8..3.0).contains(&ratio),
            "{d}: {:.0} mm^2 for r = 7 mm (disc: {disc:.0})",
            areas[2]
        );
    }
}

#[test]
fn pulmonary_atresia_disconnects_the_pa_and_keeps_its_branches() {
    let d: Diagnosis = "VSD+PuA".parse().unwrap();
    let plan = SubjectPlan {
        name: "p".into(),
        index: 3,
        diagnosis: d,
        split: Split::Train,
    };
    let (params, map) = generate_subject(
        &plan,
        &CohortOptions {
            size: 128,
            spacing_mm: 1.25,
            ..coarse()
        },
    )
    .unwrap();
    let chdmesh::phantom::PhantomParams::Ellipsoid(params) = params else {
        panic!("an ellipsoid-style subject")
    };
    let gap = params.pua_gap_mm.unwrap();
    assert!((4.0..8.0).contains(&gap));
    let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
    assert_eq!(r.contact_mm2["PA"]["RV"], 0.0);
    assert_eq!(r.contact_mm2["PA"]["LV"], 0.0);
    assert_eq!(r.components["PA"].count, 1);
    // Trunk and both branches survive: the PA keeps a real volume.
    assert!(
        r.components["PA"].volume_ml > 5.0,
        "{}",
        r.components["PA"].volume_ml
    );
}

#[test]
fn same_seed_gives_byte_identical_cohorts_and_another_seed_differs() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: u64| {
        let out = dir.path().join(name);
        let opts = CohortOptions {
            n: 4,
            seed,
            size: 64,
            spacing_mm: 2.5,
            image: None,
            types: vec![],
            ..CohortOptions::ellipsoid()
        };
        phantom::write_cohort(&out, &opts, &|_, _| {}).unwrap();
        out
    };
    let (a, b, c) = (run("a", 11), run("b", 11), run("c", 12));
    for f in [
        "diagnosis.csv",
        "subjects.json",
        "labels/phantom_0001.nii.gz",
        "labels/phantom_0004.nii.gz",
    ] {
        let (x, y, z) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            std::fs::read(c.join(f)).unwrap(),
        );
        assert_eq!(x, y, "{f} differs between two runs with the same seed");
        if f.ends_with(".nii.gz") {
            assert_ne!(x, z, "{f} is the same for another seed");
        }
    }
}

#[test]
fn the_written_cohort_has_its_table_and_records() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CohortOptions {
        n: 14,
        seed: 3,
        size: 64,
        spacing_mm: 2.5,
        image: None,
        types: vec![],
        ..CohortOptions::ellipsoid()
    };
    let plans = phantom::write_cohort(dir.path(), &opts, &|_, _| {})
        .unwrap()
        .plans;
    let csv = std::fs::read_to_string(dir.path().join("diagnosis.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "subject,ASD,VSD,DORV,PuA,ToF,TGA,split"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 14);
    for (row, plan) in rows.iter().zip(&plans) {
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f[0], plan.name);
        for d in Defect::ALL {
            assert_eq!(
                f[1 + d.index()],
                if plan.diagnosis.has(d) { "1" } else { "0" }
            );
        }
        assert!(["train", "validation", "test"].contains(&f[7]));
        assert!(dir
            .path()
            .join("labels")
            .join(format!("{}.nii.gz", plan.name))
            .is_file());
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("subjects.json")).unwrap()).unwrap();
    let subjects = json["subjects"].as_array().unwrap();
    assert_eq!(subjects.len(), 14);
    assert!(subjects[0]["params"]["scale"].as_f64().unwrap() > 0.5);
    assert_eq!(json["seed"], 3);
}

#[test]
fn a_normal_phantom_is_sized_like_the_real_heart() {
    // Real heart (data/real/FACTS.md), mL: LV 49.0, RV 66.9, LA 97.5, RA 113.9, Myo 87.6, Ao 47.9, PA 67.4.
    // At the reference scale each phantom chamber is within a factor 2.5 of it.
    let real = [49.0, 66.9, 97.5, 113.9, 87.6, 47.9, 67.4];
    let mut params = HeartParams::sample(&Diagnosis::NORMAL, &mut phantom_rng(1, 0)).unwrap();
    params.scale = 1.0;
    let map = build_label_map(
        &params,
        &CohortOptions {
            size: 128,
            spacing_mm: 1.25,
            ..coarse()
        },
    )
    .unwrap();
    let ml = map.voxel_volume() / 1000.0;
    for (s, real_ml) in Structure::ALL.iter().zip(real) {
        let v = map.count(*s) as f64 * ml;
        assert!(
            v > real_ml / 2.5 && v < real_ml * 2.5,
            "{s}: {v:.1} mL vs real {real_ml}"
        );
    }
}

#[test]
fn previews_of_every_cohort_type_show_a_heart() {
    let dir = tempfile::tempdir().unwrap();
    for (i, (t, _)) in phantom::IMAGECHD_COMPOSITION.iter().enumerate() {
        let d: Diagnosis = t.parse().unwrap();
        let plan = SubjectPlan {
            name: format!("p{i}"),
            index: i,
            diagnosis: d,
            split: Split::Train,
        };
        let (_, map) = generate_subject(
            &plan,
            &CohortOptions {
                size: 96,
                spacing_mm: 1.7,
                ..coarse()
            },
        )
        .unwrap();
        let img = chdmesh::picture::slices::render_preview(&map, t);
        // Every structure's colour shows, and the heart fills a real part of the picture.
        for s in Structure::ALL {
            let c = s.color();
            let n = img.rgb.chunks(3).filter(|p| p == &c).count();
            assert!(n > 200, "{t}: {s} covers only {n} pixels");
        }
        let fg = img
            .rgb
            .chunks(3)
            .filter(|p| Structure::ALL.iter().any(|s| s.color() == **p))
            .count();
        assert!(
            fg as f64 > 0.15 * (img.width * img.height) as f64 / 3.0,
            "{t}: heart covers {fg} pixels"
        );
        let file = dir.path().join(format!("{i}.png"));
        chdmesh::picture::slices::write_preview(&file, &map, t).unwrap();
        assert!(std::fs::metadata(&file).unwrap().len() > 5000);
    }
}
