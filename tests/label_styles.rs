//! `diagnose` on the label styles of clinical segmentations. Clinical label
//! sets (MM-WHS and most others) label no atrial septum and no RV wall
//! beside the aortic root, so the pools touch where a normal heart has
//! tissue. The corpus is built on the phantom base `wh.nii.gz` (its own
//! 0.49 x 0.49 x 0.625 mm grid) and on normal phantoms at 1.25 mm: those
//! walls painted through as such labellers do (`unlabel_septum`) must read
//! Normal; openings of 3-20 mm cut through the septa (`cut_septal_opening`)
//! must read as the defect. The second patient `ct1002.nii.gz` (MM-WHS
//! labels, never used to set a threshold) is the test heart: never a
//! confident CHD, and openings cut into it found.

use chdmesh::base::anatomy::{Diagnosis, LabelConvention, Reading, Structure};
use chdmesh::diagnose::{analyse, TopologyReport, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::messy::{cut_septal_opening, unlabel_septum};
use chdmesh::labelmap::{nifti, resample, Crop, LabelMap};
use chdmesh::model::contacts::subject_contacts;
use chdmesh::phantom::real::BaseChoice;
use chdmesh::phantom::{generate_subject, CohortOptions, SubjectPlan};

use crate::util::{real_arg, real_map};

fn cropped(map: &LabelMap) -> LabelMap {
    Crop::around(map, |l| l != 0, [8; 3]).unwrap().extract(map)
}

fn read(m: &LabelMap) -> TopologyReport {
    analyse(m, DEFAULT_MIN_CONTACT_MM2)
}

/// Both walls painted through: pools at most `gap` mm apart (the RV wall
/// at most 6 mm: it is no thicker, and beyond that the paint would reach
/// the LV) joined but for a one-voxel line, broken over `brk` mm where the
/// gap was thinnest.
fn unlabelled(map: &LabelMap, gap: f64, brk: f64) -> LabelMap {
    use Structure::*;
    let m = unlabel_septum(map, LA, RA, gap, brk);
    unlabel_septum(&m, Ao, RV, gap.min(6.0), brk)
}

/// A CHD the report holds for certain (an uncertain defect is not one).
fn confident_chd(r: &TopologyReport) -> bool {
    matches!(r.reading(), Reading::Heart(d) if d != Diagnosis::NORMAL)
}

#[test]
fn the_phantom_base_with_its_septa_unlabelled_reads_normal() {
    let Some(map) = real_map() else { return };
    let map = cropped(map);
    for gap in [4.0, 6.0, 10.0] {
        for brk in [0.0, 2.0, 4.0, 8.0] {
            let r = read(&unlabelled(&map, gap, brk));
            let what = format!("gap {gap} mm, break {brk} mm: {}", r.diagnosis_text());
            assert!(!confident_chd(&r), "{what}");
            if brk > 0.0 {
                assert!(
                    r.contact(Structure::LA, Structure::RA) > DEFAULT_MIN_CONTACT_MM2,
                    "{what}"
                );
            }
            if brk <= 4.0 {
                assert!(r.is(&Diagnosis::NORMAL), "{what}");
            }
        }
    }
}

/// A normal phantom with its atrial septum left out whole and smoothed (a
/// labeller's soft brush, or a reconstruction, keeps no one-voxel line):
/// the contact is wider than any opening the rim rule reads, and the heart
/// is Normal with the ASD uncertain, never a confident ASD.
#[test]
fn a_septum_left_out_whole_is_no_confident_asd() {
    use chdmesh::diagnose::septum::MAX_ATRIAL_OPENING_MM2;
    let opts = CohortOptions {
        shape: chdmesh::phantom::real::ShapeOptions {
            clinical_labels: 1.0,
            ..Default::default()
        },
        ..CohortOptions::default()
    };
    let plan = SubjectPlan {
        name: "s".into(),
        index: 0,
        diagnosis: Diagnosis::NORMAL,
        split: Split::Train,
    };
    let (_, map) = generate_subject(&plan, &opts).unwrap();
    let smoothed = smoothed_labels(&map, 1.0);
    let r = read(&smoothed);
    assert!(
        r.contact(Structure::LA, Structure::RA) > MAX_ATRIAL_OPENING_MM2,
        "{}",
        r.diagnosis_text()
    );
    assert!(!confident_chd(&r), "{}", r.diagnosis_text());
    assert!(
        r.diagnosis_text().contains("ASD uncertain"),
        "{}",
        r.diagnosis_text()
    );
}

/// Each label's indicator blurred (Gaussian, `sigma` voxels), the largest
/// at each voxel: a label map smoothed without a label's own shape rules.
fn smoothed_labels(map: &LabelMap, sigma: f64) -> LabelMap {
    let mut best = vec![(0.0f32, 0u8); map.len()];
    for label in 0..=7u8 {
        let mut f: Vec<f32> = map
            .data
            .iter()
            .map(|&l| f32::from(u8::from(l == label)))
            .collect();
        chdmesh::labelmap::blur::gaussian_blur(&mut f, map.dims, [sigma; 3]);
        for (b, &v) in best.iter_mut().zip(&f) {
            if v > b.0 {
                *b = (v, label);
            }
        }
    }
    let mut out = map.clone();
    out.data = best.into_iter().map(|b| b.1).collect();
    out
}

#[test]
fn openings_cut_through_the_phantom_bases_septa_read_as_the_defect() {
    let Some(map) = real_map() else { return };
    let map = cropped(map);
    for d in [3.0, 5.0, 8.0, 12.0, 20.0] {
        for (a, b, defect) in [
            (Structure::LA, Structure::RA, "ASD"),
            (Structure::LV, Structure::RV, "VSD"),
        ] {
            let m = cut_septal_opening(&map, a, b, d / 2.0, 12.0).unwrap();
            let r = read(&m);
            assert!(
                r.is(&defect.parse().unwrap()),
                "{defect} of {d} mm reads {}",
                r.diagnosis_text()
            );
        }
    }
}

#[test]
fn normal_phantoms_with_unlabelled_septa_read_normal() {
    for index in 0..3 {
        let plan = SubjectPlan {
            name: format!("s{index}"),
            index,
            diagnosis: Diagnosis::NORMAL,
            split: Split::Train,
        };
        let (_, map) = generate_subject(&plan, &CohortOptions::default()).unwrap();
        for brk in [2.5, 5.0] {
            let r = read(&unlabelled(&map, 10.0, brk));
            assert!(
                r.is(&Diagnosis::NORMAL),
                "phantom {index}, break {brk} mm: {}",
                r.diagnosis_text()
            );
            assert!(
                r.contact(Structure::LA, Structure::RA) > 0.0,
                "phantom {index}: no contact made"
            );
        }
    }
}

/// The training's contact classes: an unlabelled septum and an artery's
/// contact with a ventricle it does not leave are in neither class (a
/// Normal template must not learn an ASD or an override from them), while
/// an opening cut through the septum is a contact the type has.
#[test]
fn the_training_contact_classes_leave_unlabelled_septa_out() {
    use Structure::*;
    let plan = SubjectPlan {
        name: "s0".into(),
        index: 0,
        diagnosis: Diagnosis::NORMAL,
        split: Split::Train,
    };
    let (_, map) = generate_subject(&plan, &CohortOptions::default()).unwrap();
    let class = |m: &LabelMap, a: Structure, b: Structure| {
        let c = subject_contacts(m);
        let (i, j) = (a.index(), b.index());
        (
            c.separated[i][j],
            c.touching[i][j],
            c.separated[j][i],
            c.touching[j][i],
        )
    };
    assert_eq!(
        class(&map, LA, RA),
        (1.0, 0.0, 1.0, 0.0),
        "walls labelled: separated"
    );
    let styled = unlabelled(&map, 10.0, 2.5);
    let r = read(&styled);
    assert!(r.contact(LA, RA) >= DEFAULT_MIN_CONTACT_MM2);
    assert!(r.contact(Ao, RV) >= DEFAULT_MIN_CONTACT_MM2);
    assert_eq!(
        class(&styled, LA, RA),
        (0.0, 0.0, 0.0, 0.0),
        "unlabelled atrial septum"
    );
    assert_eq!(
        class(&styled, Ao, RV),
        (0.0, 0.0, 0.0, 0.0),
        "RV wall at the aortic root"
    );
    assert_eq!(
        class(&styled, LA, LV).1,
        1.0,
        "an atrium still touches its ventricle"
    );
    let cut = cut_septal_opening(&map, LA, RA, 4.0, 12.0).unwrap();
    assert!(
        read(&cut).is(&"ASD".parse().unwrap()),
        "{}",
        read(&cut).diagnosis_text()
    );
    assert_eq!(class(&cut, LA, RA), (0.0, 1.0, 0.0, 1.0), "an ASD touches");
}

/// A user's own normal segmentation in a clinical label style serves as a
/// phantom base: read on its own grid (where the unlabelled septum shows as
/// such; at the base's 1.25 mm it would read as an ASD) it is Normal, its
/// septa are restored, and the subjects built on it read as their types.
#[test]
fn a_base_in_a_clinical_label_style_builds_subjects_of_their_type() {
    let Some(map) = real_map() else { return };
    let styled = unlabelled(&cropped(map), 10.0, 2.5);
    assert!(read(&styled).contact(Structure::LA, Structure::RA) >= DEFAULT_MIN_CONTACT_MM2);
    let coarse = read(&resample::resample_isotropic(&styled, 1.25));
    assert!(
        !coarse.is(&Diagnosis::NORMAL),
        "{}",
        coarse.diagnosis_text()
    );
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("clinical_base.nii.gz");
    nifti::write_label_map(&file, &styled, LabelConvention::ImageChd).unwrap();
    let opts = CohortOptions {
        bases: vec![BaseChoice::File(file, LabelConvention::ImageChd)],
        ..CohortOptions::default()
    };
    for (index, name) in ["Normal", "ASD"].into_iter().enumerate() {
        let d: Diagnosis = name.parse().unwrap();
        let plan = SubjectPlan {
            name: format!("s{index}"),
            index,
            diagnosis: d,
            split: Split::Train,
        };
        let (_, subject) = generate_subject(&plan, &opts).unwrap();
        let r = read(&subject);
        assert!(
            r.is(&d),
            "{name} built on the clinical base reads {}",
            r.diagnosis_text()
        );
    }
}

#[test]
fn the_second_patient_is_no_confident_chd_and_openings_cut_into_it_are_found() {
    let Some(path) = real_arg("ct1002.nii.gz") else {
        return;
    };
    let map =
        nifti::read_label_map(std::path::Path::new(&path), LabelConvention::MmwhsRaw).unwrap();
    let map = cropped(&map);
    let r = read(&map);
    eprintln!("ct1002: {} ({:?})", r.diagnosis_text(), r.notes);
    assert!(!confident_chd(&r), "{}", r.diagnosis_text());
    assert_eq!(r.reading().heart(), Some(&Diagnosis::NORMAL));
    for d in [5.0, 8.0, 12.0, 20.0] {
        let asd =
            read(&cut_septal_opening(&map, Structure::LA, Structure::RA, d / 2.0, 12.0).unwrap());
        assert!(
            asd.is(&"ASD".parse().unwrap()),
            "ASD of {d} mm reads {}",
            asd.diagnosis_text()
        );
        let vsd =
            read(&cut_septal_opening(&map, Structure::LV, Structure::RV, d / 2.0, 12.0).unwrap());
        // Its unlabelled RV wall beside the root lies far from the VSD: no override.
        let vsd_only: Diagnosis = "VSD".parse().unwrap();
        assert_eq!(
            vsd.reading().heart(),
            Some(&vsd_only),
            "VSD of {d} mm reads {}",
            vsd.diagnosis_text()
        );
        assert!(
            vsd.why.aorta.override_gap_mm.is_some_and(|g| g > 12.0),
            "{:?}",
            vsd.why.aorta
        );
    }
}
