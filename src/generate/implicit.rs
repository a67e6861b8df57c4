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

use tch::Tensor;

use crate::anatomy::Diagnosis;
use crate::error::Result;
use crate::generate::flow::{shape_code, CodeSource};
use crate::labelmap::LabelMap;
use crate::model::checkpoint::LoadedModel;
use crate::model::fit::reconstruct_label_maps;
use crate::model::template::cube_grid;
use crate::topology;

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
pub fn diagnose(map: &LabelMap) -> String {
    topology::analyse(map, topology::DEFAULT_MIN_CONTACT_MM2).diagnosis
}
