//! The real-anatomy phantom style: volumes against the real heart,
//! determinism, strong deformations, defect sizes in the record, and the
//! errors for a base that is not a normal whole heart.

use chdmesh::base::anatomy::{Diagnosis, LabelConvention, Structure};
use chdmesh::diagnose::{analyse, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::nifti;
use chdmesh::phantom::real::{BaseChoice, ShapeOptions, Variation, VsdSite};
use chdmesh::phantom::{self, generate_subject, CohortOptions, PhantomParams, SubjectPlan};

fn plan(d: &str, index: usize) -> SubjectPlan {
    SubjectPlan {
        name: format!("s{index}"),
        index,
        diagnosis: d.parse().unwrap(),
        split: Split::Train,
    }
}

fn real_params(p: &PhantomParams) -> &phantom::real::RealParams {
    match p {
        PhantomParams::Real(r) => r,
        PhantomParams::Ellipsoid(_) => panic!("not a real-style subject"),
    }
}

/// The default cohort options with the population's variation.
fn population() -> CohortOptions {
    CohortOptions {
        shape: ShapeOptions {
            variation: Variation::Population,
            ..ShapeOptions::default()
        },
        ..CohortOptions::default()
    }
}

/// The real heart's volumes (mL) in FACTS.md, measured with skimage on the
/// full-resolution map: LV, RV, LA, RA, Myo, Ao, PA.
const REAL_HEART_ML: [f64; 7] = [48.976, 66.879, 97.494, 113.879, 87.584, 47.909, 67.365];

#[test]
fn normal_subjects_keep_every_volume_within_ten_percent_of_the_real_heart() {
    let opts = CohortOptions::default();
    let mut worst = [0.0f64; 7];
    for i in 0..12 {
        let (_, map) = generate_subject(&plan("Normal", i), &opts).unwrap();
        let ml = map.voxel_volume() / 1000.0;
        for (k, s) in Structure::ALL.iter().enumerate() {
            let change = map.count(*s) as f64 * ml / REAL_HEART_ML[k] - 1.0;
            assert!(
                change.abs() <= 0.10,
                "subject {i} {s}: {:+.1} %",
                change * 100.0
            );
            worst[k] = worst[k].max(change.abs());
        }
    }
    // The subjects do vary: not every structure stays within 1 %.
    assert!(worst.iter().any(|w| *w > 0.03), "{worst:?}");
}

/// The population variation spreads every chamber's volume as adults'
/// do (a coefficient of variation of 15 % or more over 24 normal
/// subjects; the narrow cohort's stays within 10 % of the base), and each
/// subject reads Normal.
#[test]
fn population_variation_spreads_the_chambers_as_adults_vary() {
    let opts = population();
    let n = 24;
    let volumes: Vec<[f64; 7]> = (0..n)
        .map(|i| {
            let (_, map) = generate_subject(&plan("Normal", i), &opts).unwrap();
            let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
            assert!(
                r.is(&Diagnosis::NORMAL),
                "subject {i}: {}",
                r.diagnosis_text()
            );
            let ml = map.voxel_volume() / 1000.0;
            Structure::ALL.map(|s| map.count(s) as f64 * ml)
        })
        .collect();
    for (k, s) in Structure::ALL.iter().enumerate() {
        let x: Vec<f64> = volumes.iter().map(|v| v[k]).collect();
        let mean = x.iter().sum::<f64>() / n as f64;
        let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        eprintln!("{s}: mean {mean:.1} mL, CV {:.1} %", 100.0 * sd / mean);
        if s.is_blood_pool() {
            assert!(sd / mean >= 0.15, "{s}: CV {:.1} %", 100.0 * sd / mean);
        }
    }
}

/// Every subject's myocardium keeps the base's genus (0: no wall
/// perforated, a subaortic VSD a notch under the aortic valve), ToF's
/// hypertrophied RV wall above all; a muscular VSD is one hole through the
/// septum. The ToF subjects' myocardium
/// is larger than the other types' (the hypertrophy).
#[test]
fn population_subjects_have_walls_without_holes() {
    use chdmesh::labelmap::topology::genus;
    let opts = population();
    let myo_ml = |d: &str, i: usize| {
        let (p, map) = generate_subject(&plan(d, i), &opts).unwrap();
        let r = real_params(&p);
        let g = genus(&map, Structure::Myo.label());
        assert_eq!(g, 0, "{d} subject {i}: myocardium of genus {g}");
        if d.contains("ToF") {
            assert!(r.defects.rv_wall_mm.is_some());
        }
        map.count(Structure::Myo) as f64 * map.voxel_volume() / 1000.0
    };
    let tof: Vec<f64> = (0..4).map(|i| myo_ml("VSD+ToF", i)).collect();
    let vsd: Vec<f64> = (0..4).map(|i| myo_ml("VSD", i)).collect();
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    assert!(
        mean(&tof) > 1.1 * mean(&vsd),
        "ToF {tof:?} against VSD {vsd:?} mL"
    );
}

/// With every subject labelled as clinical label sets do, normal hearts
/// have their atria in contact through the unlabelled septum and still
/// read Normal; the record says which walls were left unlabelled.
#[test]
fn clinically_labelled_normal_subjects_touch_through_the_septum_and_read_normal() {
    let opts = CohortOptions {
        shape: ShapeOptions {
            clinical_labels: 1.0,
            ..ShapeOptions::default()
        },
        ..CohortOptions::default()
    };
    let mut styled = 0;
    for i in 0..6 {
        let (params, map) = generate_subject(&plan("Normal", i), &opts).unwrap();
        let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
        assert!(
            r.is(&Diagnosis::NORMAL),
            "subject {i}: {}",
            r.diagnosis_text()
        );
        if let Some(c) = &real_params(&params).clinical_labels {
            assert!(c.walls.iter().any(|w| w.0 == "LA|RA"), "{c:?}");
            assert!(
                r.contact(Structure::LA, Structure::RA) > 0.0,
                "subject {i}: no atrial contact"
            );
            styled += 1;
        }
    }
    assert!(styled >= 5, "only {styled} of 6 subjects kept their style");
}

/// TGA and DORV re-route the great arteries along new roots that join the
/// real arteries: each artery stays within 60 % of the real one's volume
/// (the new roots are longer than the real ones; bent too far, they once
/// grew loops far outside the heart, 131 mL of aorta).
#[test]
fn rerouted_arteries_keep_a_heart_sized_volume() {
    let opts = CohortOptions::default();
    for (i, d) in ["VSD+TGA", "ASD+TGA", "VSD+DORV", "VSD+DORV+TGA"]
        .iter()
        .enumerate()
    {
        for k in 0..2 {
            let (_, map) = generate_subject(&plan(d, 10 * i + k), &opts).unwrap();
            let ml = map.voxel_volume() / 1000.0;
            for s in [Structure::Ao, Structure::PA] {
                let ratio = map.count(s) as f64 * ml / REAL_HEART_ML[s.index()];
                assert!(
                    ratio < 1.6,
                    "{d} subject {k}: {s} at {ratio:.2} x the real one"
                );
            }
        }
    }
}

#[test]
fn same_seed_gives_byte_identical_real_cohorts_and_another_seed_differs() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: u64| {
        let out = dir.path().join(name);
        let opts = CohortOptions {
            n: 3,
            seed,
            types: vec!["VSD+TGA".parse().unwrap(), "VSD+ToF".parse().unwrap()],
            ..CohortOptions::default()
        };
        phantom::write_cohort(&out, &opts, &|_, _| {}).unwrap();
        out
    };
    let (a, b, c) = (run("a", 4), run("b", 4), run("c", 5));
    for f in [
        "subjects.json",
        "labels/phantom_0001.nii.gz",
        "labels/phantom_0003.nii.gz",
    ] {
        let read = |d: &std::path::Path| std::fs::read(d.join(f)).unwrap();
        assert_eq!(
            read(&a),
            read(&b),
            "{f} differs between two runs with the same seed"
        );
        if f.ends_with(".nii.gz") {
            assert_ne!(read(&a), read(&c), "{f} is the same for another seed");
        }
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("subjects.json")).unwrap()).unwrap();
    assert_eq!(json["style"], "real");
    let first = &json["subjects"][0]["params"];
    assert!(first["defects"]["vsd"]["radius_mm"].as_f64().unwrap() >= 4.0);
    assert_eq!(first["defects"]["reroute"]["aorta_from"], "RV");
    assert_eq!(first["base"], "assets/anatomy/wh-1.25mm.nii.gz");
}

/// Strong deformations (three times the cohort's rotation and field
/// amplitude) still give hearts that read as their type, with each
/// structure in one piece; rejected draws are counted.
#[test]
fn strongly_deformed_subjects_still_read_as_their_type() {
    let opts = CohortOptions {
        shape: ShapeOptions {
            deformation: 3.0,
            ..ShapeOptions::default()
        },
        ..CohortOptions::default()
    };
    let types = [
        "Normal",
        "ASD+VSD",
        "VSD+ToF",
        "VSD+TGA",
        "VSD+DORV",
        "VSD+DORV+TGA",
        "VSD+PuA",
    ];
    let mut redrawn = 0;
    for (i, t) in types.iter().enumerate() {
        let (params, map) = generate_subject(&plan(t, i), &opts).unwrap();
        let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
        assert!(
            r.is(&t.parse().unwrap()),
            "{t} reads as {}",
            r.diagnosis_text()
        );
        for s in Structure::ALL {
            assert_eq!(r.components[s.name()].count, 1, "{t}: {s}");
        }
        let p = real_params(&params);
        assert!(
            p.deformation.amplitude_mm >= 6.0,
            "{t}: {}",
            p.deformation.amplitude_mm
        );
        let rd = &p.redrawn;
        assert_eq!(
            rd.reasons.len(),
            rd.merged + rd.volume + rd.defect + rd.wall
        );
        redrawn += rd.reasons.len();
    }
    eprintln!("{redrawn} draws redrawn for {} subjects", types.len());
}

#[test]
fn a_muscular_vsd_sits_farther_from_the_aortic_valve_than_a_subaortic_one() {
    let centre = |site| {
        let opts = CohortOptions {
            shape: ShapeOptions {
                vsd_site: site,
                ..ShapeOptions::default()
            },
            ..CohortOptions::default()
        };
        let (params, map) = generate_subject(&plan("VSD", 2), &opts).unwrap();
        assert!(analyse(&map, DEFAULT_MIN_CONTACT_MM2).is(&"VSD".parse().unwrap()));
        // A muscular VSD is a hole through the septum, a subaortic one a
        // notch under the aortic valve.
        let holes = chdmesh::labelmap::topology::genus(&map, Structure::Myo.label());
        assert_eq!(holes, (site == VsdSite::Muscular) as u32, "{site:?}");
        if site == VsdSite::Muscular {
            let defects = &real_params(&params).defects;
            let closed = chdmesh::phantom::real::wall_genus(&map, defects);
            assert_eq!(closed, 0, "the muscular VSD closed leaves a hole");
        }
        let c = real_params(&params)
            .defects
            .vsd
            .as_ref()
            .unwrap()
            .centre_mm
            .unwrap();
        let ao = aortic_valve_centre(&map);
        ((c[0] - ao[0]).powi(2) + (c[1] - ao[1]).powi(2) + (c[2] - ao[2]).powi(2)).sqrt()
    };
    let (sub, mus) = (centre(VsdSite::Subaortic), centre(VsdSite::Muscular));
    assert!(
        mus > sub + 10.0,
        "subaortic {sub:.1} mm, muscular {mus:.1} mm from the aortic valve"
    );
}

/// Mean position of the LV voxels touching the aorta.
fn aortic_valve_centre(map: &chdmesh::labelmap::LabelMap) -> [f64; 3] {
    let (lv, ao) = (Structure::LV.label(), Structure::Ao.label());
    let [nx, ny, nz] = map.dims;
    let (mut sum, mut n) = ([0.0; 3], 0.0);
    for k in 1..nz - 1 {
        for j in 1..ny - 1 {
            for i in 1..nx - 1 {
                let v = map.index(i, j, k);
                let near = [1, nx, nx * ny]
                    .iter()
                    .any(|&s| map.data[v + s] == ao || map.data[v - s] == ao);
                if map.data[v] == lv && near {
                    let w = map.world([i as f64, j as f64, k as f64]);
                    (0..3).for_each(|a| sum[a] += w[a]);
                    n += 1.0;
                }
            }
        }
    }
    sum.map(|x| x / n)
}

/// The error of building a subject on `opts`'s base.
fn refusal(opts: &CohortOptions) -> String {
    match generate_subject(&plan("Normal", 0), opts) {
        Ok(_) => panic!("the base was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_base_that_is_not_a_normal_heart_is_refused_with_the_file_and_the_cause() {
    let dir = tempfile::tempdir().unwrap();
    let (_, vsd) = generate_subject(&plan("VSD", 0), &CohortOptions::default()).unwrap();
    let file = dir.path().join("vsd_base.nii.gz");
    nifti::write_label_map(&file, &vsd, LabelConvention::ImageChd).unwrap();
    let opts = CohortOptions {
        bases: vec![BaseChoice::File(file, LabelConvention::ImageChd)],
        ..CohortOptions::default()
    };
    let e = refusal(&opts);
    assert!(
        e.contains("vsd_base.nii.gz") && e.contains("normal heart") && e.contains("VSD"),
        "{e}"
    );
    let mut no_pa = vsd.clone();
    no_pa.data.iter_mut().for_each(|l| {
        if *l == Structure::PA.label() {
            *l = 0
        }
    });
    let file = dir.path().join("no_pa.nii.gz");
    nifti::write_label_map(&file, &no_pa, LabelConvention::ImageChd).unwrap();
    let opts = CohortOptions {
        bases: vec![BaseChoice::File(file, LabelConvention::ImageChd)],
        ..CohortOptions::default()
    };
    let e = refusal(&opts);
    assert!(
        e.contains("no_pa.nii.gz") && e.contains("PA missing"),
        "{e}"
    );
}

/// A user's base in another label convention and at CT resolution works:
/// the real map itself, given as MM-WHS at 0.49 mm, builds the same kind of
/// subjects as the shipped base made from it.
#[test]
fn the_real_ct_map_itself_serves_as_a_base() {
    let Some(real) = crate::util::real_data(crate::util::WH_MAP) else {
        return;
    };
    let opts = CohortOptions {
        bases: vec![BaseChoice::File(real, LabelConvention::Mmwhs)],
        ..CohortOptions::default()
    };
    let (params, map) = generate_subject(&plan("ASD+VSD", 1), &opts).unwrap();
    assert!(analyse(&map, DEFAULT_MIN_CONTACT_MM2).is(&"ASD+VSD".parse::<Diagnosis>().unwrap()));
    assert!(real_params(&params).base.ends_with("wh.nii.gz"));
}

/// A cohort over two bases (the shipped heart and a strongly deformed
/// copy of it, written as a user's map): subjects alternate between them,
/// each records its base, and every one reads as its type.
#[test]
fn a_cohort_spans_several_bases_in_turn() {
    let dir = tempfile::tempdir().unwrap();
    let strong = CohortOptions {
        shape: ShapeOptions {
            deformation: 3.0,
            ..ShapeOptions::default()
        },
        ..CohortOptions::default()
    };
    let (_, other) = generate_subject(&plan("Normal", 7), &strong).unwrap();
    let file = dir.path().join("second_heart.nii.gz");
    nifti::write_label_map(&file, &other, LabelConvention::ImageChd).unwrap();
    let opts = CohortOptions {
        bases: vec![
            BaseChoice::Shipped,
            BaseChoice::File(file, LabelConvention::ImageChd),
        ],
        ..CohortOptions::default()
    };
    for (i, t) in ["Normal", "VSD", "ASD", "VSD+ToF"].iter().enumerate() {
        let (params, map) = generate_subject(&plan(t, i), &opts).unwrap();
        let base = &real_params(&params).base;
        assert_eq!(
            base.ends_with("second_heart.nii.gz"),
            i % 2 == 1,
            "subject {i}: {base}"
        );
        let r = analyse(&map, DEFAULT_MIN_CONTACT_MM2);
        assert!(
            r.is(&t.parse().unwrap()),
            "subject {i} ({t}): {}",
            r.diagnosis_text()
        );
    }
}

/// A population subject's labels stop its vessels where a labeller might:
/// on the shipped base, the trimmed vessels lose about their
/// cross-section times the trim, every trimmed end's cap comes back about
/// its trim nearer the heart, and the heart still reads Normal.
/// Subjects drawn with trimmed vessels record their trims.
#[test]
fn trimmed_vessel_ends_move_their_caps_towards_the_heart() {
    use chdmesh::phantom::real::vessels::{trim_vessel_ends, CAP_WINDOW_MM, MAX_TRIM_MM};
    use chdmesh::volume::conforming::caps::find_caps;
    use rand::SeedableRng;
    let base = &chdmesh::phantom::real::base::shipped().unwrap().map;
    let before = find_caps(base).caps;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (trimmed, trims) = trim_vessel_ends(base, &mut rng);
    assert!(trims.len() >= 3, "{trims:?}");
    assert!(analyse(&trimmed, DEFAULT_MIN_CONTACT_MM2).is(&Diagnosis::NORMAL));
    let after = find_caps(&trimmed).caps;
    let ml = base.voxel_volume() / 1000.0;
    let mut expected = [0.0f64; 8];
    for t in &trims {
        assert!((1.0..=MAX_TRIM_MM).contains(&t.trim_mm), "{t:?}");
        let old = before.iter().find(|c| c.name == t.vessel).unwrap();
        let new = after.iter().find(|c| c.name == t.vessel);
        let new = new.unwrap_or_else(|| panic!("{} lost its cap: {after:?}", t.vessel));
        let inwards: f64 = -(0..3)
            .map(|k| (new.origin[k] - old.origin[k]) * old.normal[k])
            .sum::<f64>();
        assert!(
            inwards >= t.trim_mm - CAP_WINDOW_MM.0 && inwards <= t.trim_mm + CAP_WINDOW_MM.1,
            "{}: the cap moved {inwards:.1} mm inwards for a trim of {:.1}",
            t.vessel,
            t.trim_mm
        );
        let s = old.structure().label() as usize;
        expected[s] += std::f64::consts::PI * old.radius_mm.powi(2) * t.trim_mm / 1000.0;
    }
    for s in Structure::ALL {
        let lost = (base.count(s) - trimmed.count(s)) as f64 * ml;
        let e = expected[s.label() as usize];
        // The trim also takes the rounded end beyond the old plane.
        assert!(
            (e == 0.0 && lost == 0.0) || (lost > 0.5 * e && lost < 3.0 * e + 2.0),
            "{s}: {lost:.2} mL removed for an expected {e:.2}"
        );
    }
    let mut opts = population();
    opts.shape.trimmed_vessels = 1.0;
    let (p, _) = generate_subject(&plan("Normal", 0), &opts).unwrap();
    assert!(real_params(&p)
        .vessel_ends
        .as_ref()
        .is_some_and(|v| !v.is_empty()));
    let (p, _) = generate_subject(&plan("Normal", 0), &population()).unwrap();
    assert!(
        real_params(&p).vessel_ends.is_none(),
        "no share: the base's ends"
    );
}
