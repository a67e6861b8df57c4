//! Implicit sampling: a label map decoded straight from a sampled shape
//! code on a grid over the model's cube, no template and no meshes. This is
//! how the DeepSDF baselines generate anatomies (the paper's Figure 7: the
//! diagnosis fixed, shape codes sampled), and it lets SDF4CHD be sampled the
//! same way for a like-for-like comparison of diagnosis consistency.
//!
//! The reconstruction without the correction is used (s0, the one that
//! exists for every architecture; generated meshes never use the
//! correction either), labelled as everywhere else (argmax channel,
//! background where every channel is below 0.5), with nothing removed
//! (no largest-component filter), and read by the topology checker at its
//! default threshold.

use std::path::Path;

use tch::Tensor;

use crate::base::anatomy::{Diagnosis, LabelConvention, Reading};
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::generate::flow::{shape_code, CodeSource};
use crate::labelmap::nifti;
use crate::labelmap::LabelMap;
use crate::model::checkpoint::LoadedModel;
use crate::model::fit::reconstruct_label_maps;
use crate::model::template::cube_grid;

/// Subject `index` of a run with `seed`: its code from `source`, decoded
/// on a `size`^3 grid over the model's cube.
pub fn sample_label_map(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    source: &CodeSource,
    seed: u64,
    index: usize,
    size: usize,
) -> Result<LabelMap> {
    let z_s = shape_code(model, source, seed, index)?;
    let z_ds = Tensor::zeros_like(&z_s);
    let (dims, affine) = cube_grid(&model.config.mapping, size);
    Ok(reconstruct_label_maps(model, diagnosis, &z_s, &z_ds, dims, affine).0)
}

/// `diagnose` on a sampled label map (the checker's default threshold).
pub fn diagnose(map: &LabelMap) -> Reading {
    diagnose::read_heart(map)
}

/// What `chdmesh sample` decodes: types, count, codes, grid and filter.
#[derive(Clone, Debug)]
pub struct SampleRun {
    pub types: Vec<Diagnosis>,
    pub n: usize,
    pub seed: u64,
    /// `TrainingStats`, `TrainingSpan` or `Prior`.
    pub code: CodeSource,
    pub size: usize,
    /// Keep each structure's largest connected component before `diagnose`.
    pub largest_component: bool,
    /// Also write every label map (`<out>/<type>/<index>.nii.gz`).
    pub write_maps: bool,
}

/// `chdmesh sample`: `run.n` implicit samples of every type, each read by
/// `diagnose`; writes `samples.csv` (one row per sample) and `samples.md`
/// (one consistency row per type) into `out` and returns the table.
/// `progress` gets each sample's type, index and diagnosis.
pub fn sample_report(
    model: &LoadedModel,
    model_dir: &Path,
    run: &SampleRun,
    out: &Path,
    progress: &dyn Fn(&Diagnosis, usize, &Reading),
) -> Result<String> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mut csv = String::from("type,index,diagnosed,consistent\n");
    let mut md = format!(
        "Implicit samples of {} ({}, {} per type, seed {}, codes {}, {}^3 grid{}): `diagnose` = the requested type\n\n\
         | type | subjects | consistent | rate |\n|---|---|---|---|\n",
        model_dir.display(),
        model.config.preset,
        run.n,
        run.seed,
        run.code.describe(),
        run.size,
        if run.largest_component { ", largest component per structure" } else { "" }
    );
    for d in &run.types {
        let mut ok = 0;
        for i in 0..run.n {
            let mut map = sample_label_map(model, d, &run.code, run.seed, i, run.size)?;
            if run.largest_component {
                diagnose::keep_largest_components(&mut map);
            }
            let diagnosed = diagnose(&map);
            let consistent = diagnosed.is(d);
            ok += consistent as usize;
            csv.push_str(&format!("{d},{i},{diagnosed},{consistent}\n"));
            if run.write_maps {
                let dir = out.join(d.to_string().replace('+', "_"));
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                let file = dir.join(format!("{i:04}.nii.gz"));
                nifti::write_label_map(&file, &map, LabelConvention::ImageChd)?;
            }
            progress(d, i, &diagnosed);
        }
        md.push_str(&format!(
            "| {d} | {} | {ok} | {:.0} % |\n",
            run.n,
            100.0 * ok as f64 / run.n.max(1) as f64
        ));
    }
    crate::base::fsutil::write_atomic(&out.join("samples.csv"), csv.as_bytes())?;
    crate::base::fsutil::write_atomic(&out.join("samples.md"), md.as_bytes())?;
    Ok(md)
}
