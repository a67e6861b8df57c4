//! Image-segmentation pairs as an nnU-Net v2 raw dataset
//! (`chdmesh nnunet-export`), the layout segmentation users already use:
//!
//! ```text
//! Dataset042_CHD/
//!   dataset.json          channel_names, labels, numTraining, file_ending
//!                         (+ chd_types per case and chdmesh's provenance)
//!   imagesTr/case_0000_0000.nii.gz   the synthetic image (channel 0)
//!   labelsTr/case_0000.nii.gz        its label map (ImageCHD labels 0..7)
//!   cases.csv             case, source, subject, type
//!   appearance.json       what was drawn for every image
//! ```
//!
//! Cases come from phantom cohorts (`labels/*.nii.gz` + `diagnosis.csv`)
//! and from generated runs (`<subject>/labels.nii.gz` + `record.json`; only
//! subjects whose label map is diagnosed as their requested type, so a
//! training label never contradicts its type). Each label map is padded
//! with background to a field of view of at least `fov_mm` per axis
//! (generated maps are cropped tight around the heart), and image and
//! label map are written on that one grid with byte-identical affines.
//! The dataset folder is written whole and never replaces a non-empty one.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use super::{synthesize, Appearance, ImageMode, SynthOptions};
use crate::base::anatomy::{Diagnosis, LabelConvention, Structure};
use crate::base::error::{Error, Result};
use crate::base::fsutil::{write_atomic, write_dir_atomically, ExistingDir};
use crate::labelmap::dataset::CohortDir;
use crate::labelmap::{nifti, LabelMap};

/// Where a case's label map comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Source {
    Phantom,
    Generated,
}

/// One label map to pair with an image.
#[derive(Clone, Debug, PartialEq)]
pub struct Case {
    pub source: Source,
    pub subject: String,
    pub diagnosis: Diagnosis,
    pub labels: PathBuf,
}

/// The cases of a phantom cohort folder, in its table's order.
pub fn phantom_cases(dir: &Path) -> Result<Vec<Case>> {
    let folder = CohortDir::new(dir);
    Ok(folder
        .read_table()?
        .into_iter()
        .map(|row| Case {
            source: Source::Phantom,
            labels: folder.label_path(&row.subject),
            subject: row.subject,
            diagnosis: row.diagnosis,
        })
        .collect())
}

/// What the export reads from a generated subject's `record.json`: the
/// diagnosis asked for and the one its label map shows. The file, not the
/// generate stage's type, is the contract, so `synth` stays below `generate`.
#[derive(serde::Deserialize)]
struct RecordDiagnosis {
    #[serde(with = "crate::base::anatomy::diagnosis_text")]
    requested: Diagnosis,
    #[serde(with = "crate::base::anatomy::diagnosis_text")]
    diagnosed: Diagnosis,
    diagnosis_matches: bool,
}

/// A subject left out of an export, and why.
pub type Skipped = (String, String);

/// The cases of a generated run (`generate` or `cohort` output), sorted by
/// subject, and the subjects left out with the reason.
pub fn generated_cases(dir: &Path) -> Result<(Vec<Case>, Vec<Skipped>)> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("record.json").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no subject folders (with record.json) in this generated run",
            dir.display()
        )));
    }
    let (mut cases, mut skipped) = (Vec::new(), Vec::new());
    for name in names {
        let record_path = dir.join(&name).join("record.json");
        let bytes = std::fs::read(&record_path).map_err(|e| Error::io(&record_path, e))?;
        let record: RecordDiagnosis = serde_json::from_slice(&bytes)
            .map_err(|e| Error::format(&record_path, format!("not a subject record: {e}")))?;
        if !record.diagnosis_matches {
            skipped.push((
                name,
                format!(
                    "its label map is diagnosed {}, not {}",
                    record.diagnosed, record.requested
                ),
            ));
            continue;
        }
        cases.push(Case {
            source: Source::Generated,
            labels: dir.join(&name).join("labels.nii.gz"),
            subject: name,
            diagnosis: record.requested,
        });
    }
    Ok((cases, skipped))
}

/// `map` grown with background, evenly on both sides, until every axis
/// spans at least `fov_mm`; never cropped.
pub fn pad_to_fov(map: &LabelMap, fov_mm: f64) -> Result<LabelMap> {
    let spacing = map.spacing();
    let dims: [usize; 3] =
        std::array::from_fn(|a| map.dims[a].max((fov_mm / spacing[a]).ceil() as usize));
    let n: usize = dims.iter().product();
    if n > super::MAX_VOXELS {
        return Err(Error::Invalid(format!(
            "a field of view of {fov_mm} mm at {spacing:?} mm needs the grid {dims:?} ({n} voxels, at most {}): lower `fov_mm`",
            super::MAX_VOXELS
        )));
    }
    let lo: [usize; 3] = std::array::from_fn(|a| (dims[a] - map.dims[a]) / 2);
    let mut out = LabelMap::new(dims, map.affine);
    let origin = map.world(lo.map(|x| -(x as f64)));
    for (r, x) in origin.into_iter().enumerate() {
        out.affine[(r, 3)] = x;
    }
    let [nx, ny, nz] = map.dims;
    for k in 0..nz {
        for j in 0..ny {
            let src = map.index(0, j, k);
            let dst = out.index(lo[0], j + lo[1], k + lo[2]);
            out.data[dst..dst + nx].copy_from_slice(&map.data[src..src + nx]);
        }
    }
    Ok(out)
}

/// How the dataset is made.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    pub synth: SynthOptions,
    /// Smallest field of view per axis (mm).
    pub fov_mm: f64,
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportSummary {
    pub cases: usize,
    pub seconds_per_image: f64,
}

/// The dataset folder's name must be nnU-Net's `DatasetXXX_Name`.
pub fn check_dataset_name(out: &Path) -> Result<()> {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ok = name.strip_prefix("Dataset").is_some_and(|rest| {
        let (id, tail) = rest.split_at(rest.len().min(3));
        id.len() == 3
            && id.bytes().all(|b| b.is_ascii_digit())
            && tail.len() > 1
            && tail.starts_with('_')
            && tail[1..]
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "{}: nnU-Net dataset folders are named DatasetXXX_Name (three digits, e.g. Dataset042_CHD)",
            out.display()
        )))
    }
}

/// The case identifier of the `i`-th case.
pub fn case_id(i: usize) -> String {
    format!("case_{i:04}")
}

/// Writes the dataset (see the module docs); cases run in parallel.
pub fn export(out: &Path, cases: &[Case], opts: &ExportOptions) -> Result<ExportSummary> {
    check_dataset_name(out)?;
    opts.synth.check()?;
    if cases.is_empty() {
        return Err(Error::Invalid("no cases to export".into()));
    }
    Error::check_range("fov_mm", opts.fov_mm, (0.0, 2000.0), "mm")?;
    let clock = std::time::Instant::now();
    let appearances = write_dir_atomically(out, ExistingDir::RefuseNonEmpty, |tmp| {
        for sub in ["imagesTr", "labelsTr"] {
            std::fs::create_dir(tmp.join(sub)).map_err(|e| Error::io(&tmp.join(sub), e))?;
        }
        let appearances: Vec<Appearance> = cases
            .par_iter()
            .enumerate()
            .map(|(i, c)| write_case(tmp, &case_id(i), c, opts))
            .collect::<Result<_>>()?;
        write_atomic(&tmp.join("dataset.json"), &dataset_json(cases, opts)?)?;
        write_atomic(&tmp.join("cases.csv"), cases_csv(cases).as_bytes())?;
        let by_case: serde_json::Map<String, serde_json::Value> = appearances
            .iter()
            .enumerate()
            .map(|(i, a)| Ok((case_id(i), serde_json::to_value(a)?)))
            .collect::<Result<_>>()?;
        write_atomic(
            &tmp.join("appearance.json"),
            &serde_json::to_vec_pretty(&by_case)?,
        )?;
        Ok(appearances)
    })?;
    Ok(ExportSummary {
        cases: appearances.len(),
        seconds_per_image: clock.elapsed().as_secs_f64() / appearances.len() as f64,
    })
}

fn write_case(dir: &Path, id: &str, case: &Case, opts: &ExportOptions) -> Result<Appearance> {
    let map = nifti::read_label_map(&case.labels, LabelConvention::ImageChd)?;
    let map = pad_to_fov(&map, opts.fov_mm)?;
    let image = synthesize(&map, &opts.synth, id).map_err(|e| match e {
        Error::Invalid(why) => Error::format(&case.labels, why),
        e => e,
    })?;
    image.write(&dir.join("imagesTr").join(format!("{id}_0000.nii.gz")))?;
    nifti::write_label_map(
        &dir.join("labelsTr").join(format!("{id}.nii.gz")),
        &map,
        LabelConvention::ImageChd,
    )?;
    Ok(image.appearance)
}

/// nnU-Net v2's `dataset.json`: the four required keys, the label names,
/// and what chdmesh adds (the type of every case, the provenance).
fn dataset_json(cases: &[Case], opts: &ExportOptions) -> Result<Vec<u8>> {
    let mut labels = serde_json::Map::new();
    labels.insert("background".into(), 0.into());
    for s in Structure::ALL {
        labels.insert(s.name().into(), s.label().into());
    }
    // "CT" selects nnU-Net's CT normalisation; other names get z-scoring.
    let channel = match opts.synth.mode {
        ImageMode::Ct => "CT",
        ImageMode::Random => "synthetic",
    };
    let types: serde_json::Map<String, serde_json::Value> = cases
        .iter()
        .enumerate()
        .map(|(i, c)| (case_id(i), c.diagnosis.to_string().into()))
        .collect();
    let json = serde_json::json!({
        "name": "chdmesh synthetic CHD image-segmentation pairs",
        "description": "Synthetic images from chdmesh's appearance model paired with whole-heart label maps of congenital heart defects",
        "channel_names": {"0": channel},
        "labels": labels,
        "numTraining": cases.len(),
        "file_ending": ".nii.gz",
        "chd_types": types,
        "chdmesh": {
            "version": env!("CARGO_PKG_VERSION"),
            "mode": opts.synth.mode.name(),
            "seed": opts.synth.seed,
            "options": serde_json::to_value(&opts.synth)?,
            "fov_mm": opts.fov_mm,
            "label_convention": LabelConvention::ImageChd.name(),
        },
    });
    Ok(serde_json::to_vec_pretty(&json)?)
}

fn cases_csv(cases: &[Case]) -> String {
    let mut s = String::from("case,source,subject,type\n");
    for (i, c) in cases.iter().enumerate() {
        let source = match c.source {
            Source::Phantom => "phantom",
            Source::Generated => "generated",
        };
        s.push_str(&format!(
            "{},{source},{},{}\n",
            case_id(i),
            c.subject,
            c.diagnosis
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_names_follow_nnunet() {
        for ok in ["Dataset042_CHD", "x/Dataset001_a_b-c"] {
            assert!(check_dataset_name(Path::new(ok)).is_ok(), "{ok}");
        }
        for bad in [
            "CHD",
            "Dataset42_CHD",
            "Dataset042",
            "Dataset042_",
            "Dataset042_a b",
        ] {
            assert!(check_dataset_name(Path::new(bad)).is_err(), "{bad}");
        }
    }

    #[test]
    fn padding_keeps_every_voxel_where_it_was_in_the_world() {
        let mut map = LabelMap::isotropic([4, 5, 6], 2.0, [10.0, -3.0, 7.0]);
        let v = map.index(1, 2, 3);
        map.data[v] = 5;
        let p = pad_to_fov(&map, 20.0).unwrap();
        assert_eq!(p.dims, [10, 10, 10]);
        let (i, _) = p.data.iter().enumerate().find(|(_, &l)| l == 5).unwrap();
        let ijk = [i % 10, (i / 10) % 10, i / 100].map(|x| x as f64);
        assert_eq!(p.world(ijk), map.world([1.0, 2.0, 3.0]));
        assert_eq!(p.label_counts(), {
            let mut c = [0; 8];
            c[0] = 999;
            c[5] = 1;
            c
        });
        assert_eq!(pad_to_fov(&map, 1.0).unwrap(), map);
    }
}
