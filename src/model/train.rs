//! Training of the SDF4CHD auto-decoder on a cohort folder
//! (`labels/<subject>.nii.gz` + `diagnosis.csv`, see [`crate::phantom`]).
//!
//! What happens, in order (the reference's `train_gen.py`, with its quirks
//! fixed):
//! 1. **Data**: every `split == train` row of `diagnosis.csv`, sorted by
//!    subject name (that is the code order). Each label map (ImageCHD
//!    labels) must contain all seven structures. Distance fields come from
//!    [`prepare_cached`] (cache in `<data>/.cache` unless told otherwise);
//!    only the sampling tables are kept in memory.
//! 2. **Cube mapping**: one for the cohort, from the world bounding boxes of
//!    the labelled voxels (voxel centres, through each map's affine): the
//!    centre of their union box, half-extent = half its largest side plus
//!    5 %.
//! 3. **Initialisation** (fresh runs): `tch::manual_seed(seed)`, the network
//!    ([`Sdf4chd::new`]), then the codes z_s and z_ds of every subject drawn
//!    N(0, 0.01^2) (from ChaCha8, see 7). The reference uses kaiming-normal (std ~0.034) with
//!    `max_norm = 1`; we use the reference's *fitting* initialisation
//!    N(0, 0.01^2) instead and no max-norm: every grid is instance-normalised
//!    before use, so the network is invariant to the codes' scale and
//!    max-norm would only interact with the code regulariser.
//! 4. **Pretraining** of the type network on the first Normal training
//!    subject (the first subject when there is none): `pretrain_steps`
//!    iterations of `mean((act(T_dec(p, T_enc(d))) - occ)^2 (occ + 1))`,
//!    `d` a random Bernoulli(0.5) type vector per iteration, points of that
//!    subject fed to T_dec directly. Own Adam (type group only), constant
//!    lr, gradients zeroed every iteration (the reference forgets to, so
//!    its gradients accumulate). Skipped for the DeepSDF baselines (their
//!    decoder needs a shape code, there is no type network alone).
//!    Baselines (`architecture` other than sdf4chd) train exactly like
//!    SDF4CHD otherwise; the phases still alternate the two optimiser groups
//!    (for the DeepSDFs the "shape" phase trains the codes alone).
//! 5. **Main steps** `0..steps`: a batch of `batch` distinct entries of the
//!    padded subject list ([`padded_subject_list`]: every type oversampled to
//!    `pad_per_type` entries, the reference's `pad_num` 10) and
//!    `points` samples per subject ([`sample_points`]), loss
//!    `2 MSE(s1, occ) + 2 MSE(s0, occ) + 0.01 mean(z^2) + w Lip + w_s S + w_t T`
//!    (w: `lipschitz_weight`, the reference's 1e-8 by default), the
//!    mean over the batch's z_s and z_ds together. `S` and `T` are the
//!    type-space contact terms of [`crate::model::contacts`] (not in the
//!    reference): separated pools must not come within a voxel of each
//!    other in the type template, touching pools must meet somewhere; their
//!    weights default to [`W_SEPARATED_SMALL`], [`W_TOUCHING_SMALL`] for
//!    the small presets and to 0 for the paper presets. Phases in steps (the
//!    reference counts epochs): steps `[0, joint_after)` alternate
//!    `alter_period` steps shape-only (flow, correction, codes) with
//!    `alter_period` steps type-only (encoder, decoder); from `joint_after`
//!    on everything trains.
//! 6. **Optimiser**: Adam (betas 0.5, 0.999, eps 1e-8, no weight decay)
//!    implemented here over the tensors, so that its moments can be saved
//!    and a resumed run matches the uninterrupted one. Three groups (type,
//!    shape, codes), each with its own step count that advances only when
//!    the group trains (the reference instead re-creates Adam, losing the
//!    moments, every alternation period). Learning rate, every group: a
//!    cosine from `lr` down to `lr / 10` over `steps`,
//!    `lr_s = lr (0.1 + 0.45 (1 + cos(pi s / steps)))`; it is applied every
//!    step (the reference's ReduceLROnPlateau never reaches its optimisers).
//!    Base lr: 1e-4 for `paper` (the reference), 5e-4 for `small` (a 24x
//!    cheaper network trained for about a tenth of the reference's steps).
//! 7. **Determinism**: the batch and the points of step `s` come from
//!    ChaCha8 seeded by SHA-256 of (seed, s, slot); nothing random runs in
//!    torch after initialisation. A run resumed from the checkpoint of step
//!    `k` therefore repeats the uninterrupted run exactly (same thread
//!    count, same machine).
//! 8. **Fine-tuning** (`init_from`): the weights and training codes of
//!    another model of the same data and network replace the
//!    initialisation and the pretraining; the schedule, phases and Adam
//!    moments are this run's, and the parent's recipe is kept in
//!    `config.json` (`init_from`). Use another seed than the parent's, or
//!    the first steps repeat its batches.
//! 9. **Output**: a model directory ([`crate::model::checkpoint`]) every
//!    `checkpoint_every` steps and at the end, with the per-step log
//!    `train_log.csv` (`step,phase,lr,loss,occ_s1,occ_s0,code_reg,lip,separated,touching,seconds`;
//!    pretraining rows have phase `pretrain`, `occ_s0` holds their weighted
//!    loss and `occ_s1` is empty).

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::Vector4;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use tch::{Kind, Tensor};

use crate::anatomy::{CubeMapping, Defect, Diagnosis, LabelConvention, Structure};
use crate::labelmap::{nifti, LabelMap};
use crate::model::checkpoint::{self, ModelConfig, TouchingPairs, TrainSettings, CODES_PATH};
use crate::model::config::{Architecture, NetworkConfig};
use crate::model::contacts::{
    self, mask_tensors, subject_contacts, ContactMasks, CONTACT_PROBE_MM,
};
use crate::model::network::{Sdf4chd, SHAPE_PATH, TYPE_PATH};
use crate::model::samples::{prepare_cached, sample_points_mixed, SubjectSamples, CHANNELS};
use crate::{Error, Result};

/// Adam's betas (the reference's).
pub const BETAS: (f64, f64) = (0.5, 0.999);
pub const ADAM_EPS: f64 = 1e-8;
/// Loss weights (the reference's; the Lipschitz one is the default of
/// [`TrainSettings::lipschitz_weight`]).
pub const W_OCC: f64 = 2.0;
pub const W_CODE: f64 = 0.01;
pub const W_LIP: f64 = 1e-8;
/// Default weights of the contact terms ([`crate::model::contacts`]) for
/// the small presets: separated pools, touching pools (over the varying
/// pairs only, [`TouchingPairs::Varying`]). The separated term is a mean
/// over all probes of what only a few leaking probes contribute (about
/// 2e-4 once trained), so its weight is large: measured on the default
/// cohort with the touching term over all pairs at 0.02, a separated
/// weight of 2 left a spurious ASD (LA-RA leak) in the templates of the
/// types without one (10 of 14 templates right), 20 removed the leaks but
/// also the ASD of most ASD types (8 of 14). Restricting the touching term
/// to the varying pairs and raising it gave the ASD back (fine-tuning the
/// 20 model 600 steps at 0.2: all 7 ASD templates right, no leak); 0.1
/// puts it at about the occupancy terms' size. The paper presets keep the
/// reference's loss (0, 0).
pub const W_SEPARATED_SMALL: f64 = 20.0;
pub const W_TOUCHING_SMALL: f64 = 0.1;
/// Margin added to the cohort box's half side.
pub const MAPPING_MARGIN: f64 = 0.05;
/// Final learning rate as a fraction of the base.
pub const LR_FLOOR: f64 = 0.1;
/// The reference's `pad_num`: rare types are oversampled to this many
/// entries of the list batches are drawn from.
pub const PAD_PER_TYPE: usize = 10;
/// Standard deviation of the initial latent codes.
pub const CODE_INIT_STD: f64 = 0.01;

static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Reads a cohort's `diagnosis.csv`: `(subject, diagnosis, split)` rows.
/// Columns `subject`, the six defects (0/1 or weights in [0, 1]) and
/// optionally `split`, in any order.
pub fn read_diagnosis_table(path: &Path) -> Result<Vec<(String, Diagnosis, String)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let subject = col("subject").ok_or_else(|| Error::format(path, "no 'subject' column"))?;
    let split = col("split");
    let defect_cols: Vec<(Defect, usize)> = Defect::ALL
        .iter()
        .map(|d| {
            col(d.name())
                .map(|c| (*d, c))
                .ok_or_else(|| Error::format(path, format!("no '{d}' column")))
        })
        .collect::<Result<_>>()?;
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize| {
            f.get(c)
                .copied()
                .ok_or_else(|| Error::format(path, format!("line {} is short", n + 2)))
        };
        let mut v = [0.0f32; Defect::COUNT];
        for (d, c) in &defect_cols {
            v[d.index()] = get(*c)?
                .parse()
                .map_err(|_| Error::format(path, format!("line {}: {} is not 0/1", n + 2, d)))?;
        }
        let diag = Diagnosis::from_weights(v)
            .map_err(|e| Error::format(path, format!("line {}: {e}", n + 2)))?;
        rows.push((
            get(subject)?.to_string(),
            diag,
            split.map_or(Ok(""), get)?.to_string(),
        ));
    }
    Ok(rows)
}

/// Everything a training run needs. [`TrainOptions::new`] fills the
/// per-preset defaults.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Cohort folder (`labels/`, `diagnosis.csv`).
    pub data: PathBuf,
    /// Model directory to write (and to resume from).
    pub out: PathBuf,
    /// Network sizes; `network.preset` names the preset (any config that
    /// validates may be given, e.g. a tiny one for tests).
    pub network: NetworkConfig,
    /// The hyper-parameters stored with the model (steps, batch, points,
    /// lr, pretraining, alternation, joint start, seed).
    pub train: TrainSettings,
    pub checkpoint_every: usize,
    /// Continue from the checkpoint in `out` when there is one.
    pub resume: bool,
    /// Fine-tune: start from this model's weights and training codes (same
    /// data and network) instead of a fresh initialisation, without
    /// pretraining, under this run's schedule and with fresh Adam moments.
    pub init_from: Option<PathBuf>,
    /// Stop after this many completed steps (a checkpoint is written), as if
    /// interrupted; the schedule still spans `steps`.
    pub stop_after: Option<usize>,
    /// An extra copy of the loss log (it is always in `out/train_log.csv`).
    pub log: Option<PathBuf>,
    /// Distance-field cache (default `<data>/.cache`).
    pub cache: Option<PathBuf>,
    /// Progress lines on stderr.
    pub progress: bool,
    /// Recorded in the config.
    pub command_line: Vec<String>,
}

impl TrainOptions {
    /// Defaults for `preset`: small (and small-displacement): 5000 steps,
    /// 4096 points, lr 5e-4; paper (and paper-displacement): 36000 steps
    /// (2000 epochs of 18 batches), 16384 points, lr 1e-4.
    /// Both: batch 4, seed 0, 500 pretraining iterations, alternation period
    /// 100 steps, joint training in the second half, a checkpoint every 500
    /// steps.
    pub fn new(data: &Path, out: &Path, preset: &str) -> Result<TrainOptions> {
        let network = NetworkConfig::from_preset(preset)?;
        let (steps, points, lr, mut contact) = if network.width == NetworkConfig::paper().width {
            (36_000, 16_384, 1e-4, [0.0, 0.0])
        } else {
            (5000, 4096, 5e-4, [W_SEPARATED_SMALL, W_TOUCHING_SMALL])
        };
        if network.architecture != Architecture::Sdf4chd {
            // The baselines train with the paper's loss: the contact term
            // shapes type templates, which they do not have (NDF's single
            // template cannot follow per-type contacts).
            contact = [0.0, 0.0];
        }
        Ok(TrainOptions {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            network,
            train: TrainSettings {
                seed: 0,
                steps,
                batch: 4,
                points,
                lr,
                pretrain_steps: 500,
                alter_period: 100,
                joint_after: steps / 2,
                pad_per_type: PAD_PER_TYPE,
                lipschitz_weight: W_LIP,
                separated_weight: contact[0],
                touching_weight: contact[1],
                touching_pairs: if contact[1] > 0.0 {
                    TouchingPairs::Varying
                } else {
                    TouchingPairs::All
                },
                uniform_fraction: 0.0,
            },
            checkpoint_every: 500,
            resume: false,
            init_from: None,
            stop_after: None,
            log: None,
            cache: None,
            progress: true,
            command_line: std::env::args().collect(),
        })
    }

    fn validate(&self) -> Result<()> {
        self.network.validate()?;
        let bad = |m: String| Err(Error::Invalid(m));
        if self.train.steps == 0 || self.train.batch == 0 || self.train.points < 4 {
            return bad(format!(
                "steps and batch must be positive and points at least 4 (got {}, {}, {})",
                self.train.steps, self.train.batch, self.train.points
            ));
        }
        if !(self.train.lipschitz_weight.is_finite() && self.train.lipschitz_weight >= 0.0) {
            return bad(format!(
                "Lipschitz weight must be non-negative (got {})",
                self.train.lipschitz_weight
            ));
        }
        for (what, w) in [
            ("separated", self.train.separated_weight),
            ("touching", self.train.touching_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return bad(format!(
                    "{what}-contact weight must be non-negative (got {w})"
                ));
            }
        }
        if !(0.0..=0.25).contains(&self.train.uniform_fraction) {
            return bad(format!(
                "the uniform share of the points must lie in [0, 0.25], the whole-grid quarter it is taken from (got {})",
                self.train.uniform_fraction
            ));
        }
        if !(self.train.lr.is_finite() && self.train.lr > 0.0) {
            return bad(format!(
                "learning rate must be positive (got {})",
                self.train.lr
            ));
        }
        if self.train.alter_period == 0 || self.checkpoint_every == 0 {
            return bad("alter_period and checkpoint_every must be positive".into());
        }
        Ok(())
    }
}

/// Training phase of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Shape,
    Type,
    Joint,
}

impl Phase {
    pub fn of(step: usize, alter_period: usize, joint_after: usize) -> Phase {
        if step >= joint_after {
            Phase::Joint
        } else if (step / alter_period).is_multiple_of(2) {
            Phase::Shape
        } else {
            Phase::Type
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Phase::Shape => "shape",
            Phase::Type => "type",
            Phase::Joint => "joint",
        }
    }
    /// Which of the groups (type, shape, codes) train.
    pub fn groups(self) -> [bool; 3] {
        match self {
            Phase::Shape => [false, true, true],
            Phase::Type => [true, false, false],
            Phase::Joint => [true, true, true],
        }
    }
}

/// The learning rate of step `step` of `steps` (cosine to `LR_FLOOR lr`).
pub fn learning_rate(lr: f64, step: usize, steps: usize) -> f64 {
    let t = step as f64 / steps.max(1) as f64;
    lr * (LR_FLOOR + (1.0 - LR_FLOOR) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}

/// Optimiser group of a VarStore variable name.
pub fn group_of(name: &str) -> Option<usize> {
    if name.starts_with(&format!("{TYPE_PATH}.")) {
        Some(0)
    } else if name.starts_with(&format!("{SHAPE_PATH}.")) {
        Some(1)
    } else if name.starts_with(&format!("{CODES_PATH}.")) {
        Some(2)
    } else {
        None
    }
}

struct AdamParam {
    name: String,
    group: usize,
    param: Tensor,
    m: Tensor,
    v: Tensor,
}

/// Adam over named tensors in three groups, with inspectable state.
/// Update (PyTorch's): `m = b1 m + (1-b1) g`, `v = b2 v + (1-b2) g^2`,
/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`, `t` the
/// group's step count. Parameters without a gradient are skipped.
pub struct Adam {
    params: Vec<AdamParam>,
    pub steps: [u64; 3],
}

impl Adam {
    /// Adam over `vars` (name, tensor), sorted by name; variables outside
    /// the three groups are ignored.
    pub fn new(vars: impl IntoIterator<Item = (String, Tensor)>) -> Adam {
        let mut params: Vec<AdamParam> = vars
            .into_iter()
            .filter_map(|(name, param)| {
                let group = group_of(&name)?;
                let m = param.zeros_like();
                let v = param.zeros_like();
                Some(AdamParam {
                    name,
                    group,
                    param,
                    m,
                    v,
                })
            })
            .collect();
        params.sort_by(|a, b| a.name.cmp(&b.name));
        Adam {
            params,
            steps: [0; 3],
        }
    }

    /// Switches gradient tracking on for the variables of the groups marked
    /// in `active` and off for the others, so that a phase's backward pass
    /// skips what it does not train (e.g. the flow's weights in a type-only
    /// step). The trained groups' gradients are unchanged.
    pub fn set_trainable(&mut self, active: [bool; 3]) {
        for p in &mut self.params {
            if p.param.requires_grad() != active[p.group] {
                let _ = p.param.set_requires_grad(active[p.group]);
            }
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.param.zero_grad();
        }
    }

    /// One step of the groups marked in `active`, at learning rate `lr`.
    pub fn step(&mut self, active: [bool; 3], lr: f64) {
        let (b1, b2) = BETAS;
        for (g, on) in active.iter().enumerate() {
            if *on {
                self.steps[g] += 1;
            }
        }
        tch::no_grad(|| {
            for p in &mut self.params {
                if !active[p.group] {
                    continue;
                }
                let grad = p.param.grad();
                if !grad.defined() {
                    continue;
                }
                let t = self.steps[p.group] as i32;
                let bc1 = 1.0 - b1.powi(t);
                let bc2 = 1.0 - b2.powi(t);
                p.m.copy_(&(&p.m * b1 + &grad * (1.0 - b1)));
                p.v.copy_(&(&p.v * b2 + &grad * &grad * (1.0 - b2)));
                let denom = p.v.sqrt() / bc2.sqrt() + ADAM_EPS;
                let update = &p.m / denom * (lr / bc1);
                p.param.copy_(&(&p.param - update));
            }
        });
    }

    /// The moments as named tensors (`m.<var>`, `v.<var>`).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len());
        for p in &self.params {
            out.push((format!("m.{}", p.name), p.m.shallow_clone()));
            out.push((format!("v.{}", p.name), p.v.shallow_clone()));
        }
        out
    }

    /// Restores moments saved by [`state`](Self::state).
    pub fn restore(
        &mut self,
        moments: &std::collections::HashMap<String, Tensor>,
        steps: [u64; 3],
    ) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for p in &mut self.params {
                for (prefix, dst) in [("m", &mut p.m), ("v", &mut p.v)] {
                    let key = format!("{prefix}.{}", p.name);
                    let src = moments.get(&key).ok_or_else(|| {
                        Error::Invalid(format!("optimizer state: '{key}' is missing"))
                    })?;
                    dst.f_copy_(src)
                        .map_err(|e| Error::Invalid(format!("optimizer state '{key}': {e}")))?;
                }
            }
            Ok(())
        })?;
        self.steps = steps;
        Ok(())
    }
}

/// A training subject in memory.
pub struct Subject {
    pub name: String,
    pub diagnosis: Diagnosis,
    pub file: PathBuf,
    pub samples: SubjectSamples,
    /// Its blood-pool contacts (the contact term's targets).
    pub contacts: ContactMasks,
}

/// World bounding box (min, max) of the labelled voxel centres of `map`;
/// `None` for an all-background map.
pub fn foreground_box(map: &LabelMap) -> Option<([f64; 3], [f64; 3])> {
    let [nx, ny, nz] = map.dims;
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if map.data[i + nx * (j + ny * k)] != 0 {
                    for (a, x) in [i, j, k].into_iter().enumerate() {
                        lo[a] = lo[a].min(x);
                        hi[a] = hi[a].max(x);
                    }
                }
            }
        }
    }
    if lo[0] == usize::MAX {
        return None;
    }
    let (mut wmin, mut wmax) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for corner in 0..8 {
        let ijk: Vec<f64> = (0..3)
            .map(|a| if (corner >> a) & 1 == 1 { hi[a] } else { lo[a] } as f64)
            .collect();
        let w = map.affine * Vector4::new(ijk[0], ijk[1], ijk[2], 1.0);
        for a in 0..3 {
            wmin[a] = wmin[a].min(w[a]);
            wmax[a] = wmax[a].max(w[a]);
        }
    }
    Some((wmin, wmax))
}

/// The cohort's cube mapping from per-subject boxes (see the module docs).
pub fn cohort_mapping(boxes: &[([f64; 3], [f64; 3])]) -> Result<CubeMapping> {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (a, b) in boxes {
        for ax in 0..3 {
            lo[ax] = lo[ax].min(a[ax]);
            hi[ax] = hi[ax].max(b[ax]);
        }
    }
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let side = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    CubeMapping::new(centre, 0.5 * side * (1.0 + MAPPING_MARGIN))
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The training data: subjects (code order), mapping and fingerprint.
pub struct Cohort {
    pub subjects: Vec<Subject>,
    pub mapping: CubeMapping,
    pub fingerprint: String,
}

/// Reads the training subjects of a cohort folder (see the module docs).
pub fn load_cohort(data: &Path, cache: &Path, progress: bool) -> Result<Cohort> {
    let table = data.join("diagnosis.csv");
    let mut rows: Vec<(String, Diagnosis)> = read_diagnosis_table(&table)?
        .into_iter()
        .filter(|(_, _, split)| split == "train")
        .map(|(s, d, _)| (s, d))
        .collect();
    if rows.is_empty() {
        return Err(Error::Invalid(format!(
            "no training subjects in {}",
            table.display()
        )));
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::format(
            &table,
            format!("subject '{}' is listed twice", w[0].0),
        ));
    }
    let mut subjects = Vec::with_capacity(rows.len());
    let mut boxes = Vec::with_capacity(rows.len());
    let mut lines = String::new();
    let start = Instant::now();
    let total = rows.len();
    for (i, (name, diagnosis)) in rows.into_iter().enumerate() {
        let file = data.join("labels").join(format!("{name}.nii.gz"));
        let map = nifti::read_label_map(&file, LabelConvention::ImageChd)?;
        let counts = map.label_counts();
        if let Some(s) = Structure::ALL
            .iter()
            .find(|s| counts[s.label() as usize] == 0)
        {
            return Err(Error::format(
                &file,
                format!(
                    "structure {} ({}, label {}) is missing: training needs all seven",
                    s.name(),
                    s.long_name(),
                    s.label()
                ),
            ));
        }
        let bytes = std::fs::read(&file).map_err(|e| Error::io(&file, e))?;
        lines.push_str(&format!(
            "{name}\t{}\t{:?}\n",
            sha256_hex(&bytes),
            diagnosis.vector()
        ));
        boxes.push(foreground_box(&map).expect("all structures present"));
        let mut samples = prepare_cached(&file, &map, cache)?;
        samples.drop_distance_fields();
        subjects.push(Subject {
            name,
            diagnosis,
            file,
            samples,
            contacts: subject_contacts(&map),
        });
        if progress {
            eprintln!(
                "train: prepared {} ({}/{total}), {:.0} s",
                subjects[i].name,
                i + 1,
                start.elapsed().as_secs_f64()
            );
        }
    }
    Ok(Cohort {
        mapping: cohort_mapping(&boxes)?,
        fingerprint: sha256_hex(lines.as_bytes()),
        subjects,
    })
}

/// Deterministic rng for (seed, domain, step, slot).
pub fn step_rng(seed: u64, domain: &str, step: usize, slot: usize) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(b"chdmesh-train");
    h.update(seed.to_le_bytes());
    h.update(domain.as_bytes());
    h.update((step as u64).to_le_bytes());
    h.update((slot as u64).to_le_bytes());
    ChaCha8Rng::from_seed(h.finalize().into())
}

/// Points `[B, N, 3]` and targets `[B, N, 7]` of the given subjects.
fn batch_tensors(
    subjects: &[&Subject],
    mapping: &CubeMapping,
    n: usize,
    n_uniform: usize,
    seed: u64,
    domain: &str,
    step: usize,
) -> (Tensor, Tensor) {
    let parts: Vec<(Vec<[f32; 3]>, Vec<[f32; CHANNELS]>)> = subjects
        .par_iter()
        .enumerate()
        .map(|(slot, s)| {
            sample_points_mixed(
                &s.samples,
                mapping,
                n,
                n_uniform,
                &mut step_rng(seed, domain, step, slot),
            )
        })
        .collect();
    let b = subjects.len() as i64;
    let p: Vec<f32> = parts
        .iter()
        .flat_map(|(p, _)| p.iter().flatten().copied())
        .collect();
    let t: Vec<f32> = parts
        .iter()
        .flat_map(|(_, t)| t.iter().flatten().copied())
        .collect();
    (
        Tensor::from_slice(&p).view([b, n as i64, 3]),
        Tensor::from_slice(&t).view([b, n as i64, CHANNELS as i64]),
    )
}

/// The list main-step batches are drawn from (the reference's `pad_num`
/// padding): every subject once, then, for every type (distinct diagnosis
/// vector) with fewer than `pad_per_type` subjects, its subjects again,
/// drawn with replacement, until it has `pad_per_type` entries. Types in
/// first-appearance order; deterministic under `seed`.
pub fn padded_subject_list(
    seed: u64,
    diags: &[[f32; Defect::COUNT]],
    pad_per_type: usize,
) -> Vec<usize> {
    let mut types: Vec<([f32; Defect::COUNT], Vec<usize>)> = Vec::new();
    for (i, d) in diags.iter().enumerate() {
        match types.iter_mut().find(|(t, _)| t == d) {
            Some((_, members)) => members.push(i),
            None => types.push((*d, vec![i])),
        }
    }
    let mut list: Vec<usize> = (0..diags.len()).collect();
    for (t, (_, members)) in types.iter().enumerate() {
        let mut rng = step_rng(seed, "pad", t, 0);
        for _ in members.len()..pad_per_type {
            list.push(members[rng.gen_range(0..members.len())]);
        }
    }
    list
}

/// The batch of a main step: `batch` distinct entries of `list` (see
/// [`padded_subject_list`]; all of them, then repeats, when it is shorter),
/// as subject indices. A padded subject can appear twice in one batch.
pub fn batch_indices(seed: u64, step: usize, list: &[usize], batch: usize) -> Vec<usize> {
    let n = list.len();
    let mut rng = step_rng(seed, "batch", step, 0);
    let mut idx = rand::seq::index::sample(&mut rng, n, batch.min(n)).into_vec();
    while idx.len() < batch {
        idx.push(rng.gen_range(0..n));
    }
    idx.into_iter().map(|i| list[i]).collect()
}

/// One main step's loss terms.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepLoss {
    pub loss: f64,
    pub occ_s1: f64,
    pub occ_s0: f64,
    pub code_reg: f64,
    pub lip: f64,
    /// The contact terms ([`crate::model::contacts`]); `None` when both
    /// weights are 0 (not computed).
    pub separated: Option<f64>,
    pub touching: Option<f64>,
}

/// A batch's contact-term inputs: weights (separated, touching), the
/// masks ([`mask_tensors`]) and the probe step in cube units.
pub struct ContactBatch {
    pub weights: [f64; 2],
    pub separated: Tensor,
    pub touching: Tensor,
    pub h: f64,
}

/// The training loss for a batch (see the module docs); returns the total
/// (a graph) and the terms.
pub fn training_loss(
    model: &Sdf4chd,
    p: &Tensor,
    occ: &Tensor,
    diag: &Tensor,
    z_s: &Tensor,
    z_ds: &Tensor,
    w_lip: f64,
    contact: Option<&ContactBatch>,
) -> (Tensor, StepLoss) {
    let flowed = model.flow(p, z_s, true);
    let (s0, s1) = model.forward_flowed(p, &flowed, diag, z_s, z_ds);
    let occ_s1 = (&s1 - occ).square().mean(Kind::Float);
    let occ_s0 = (&s0 - occ).square().mean(Kind::Float);
    let code = (z_s.square().mean(Kind::Float) + z_ds.square().mean(Kind::Float)) * 0.5;
    let lip = model.lipschitz_bound();
    let mut total = &occ_s1 * W_OCC + &occ_s0 * W_OCC + &code * W_CODE + &lip * w_lip;
    let v = |t: &Tensor| t.double_value(&[]);
    let wanted = |c: &&ContactBatch| model.cfg.has_template() && c.weights.iter().any(|&w| w > 0.0);
    let contact_terms = contact.filter(wanted).map(|c| {
        let (sep, touch) =
            contacts::contact_terms(model, &flowed.tanh(), diag, &c.separated, &c.touching, c.h);
        total = &total + &sep * c.weights[0] + &touch * c.weights[1];
        (v(&sep), v(&touch))
    });
    let terms = StepLoss {
        loss: v(&total),
        occ_s1: v(&occ_s1),
        occ_s0: v(&occ_s0),
        code_reg: v(&code),
        lip: v(&lip),
        separated: contact_terms.map(|t| t.0),
        touching: contact_terms.map(|t| t.1),
    };
    (total, terms)
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// Steps completed in total (the config's `step`).
    pub step: usize,
    /// The step this run started from (0, or the resumed checkpoint's).
    pub resumed_from: Option<usize>,
    /// Per-step losses of the main steps this run computed.
    pub losses: Vec<StepLoss>,
    /// Mean wall time of a main step (s).
    pub seconds_per_step: f64,
}

pub const LOG_HEADER: &str =
    "step,phase,lr,loss,occ_s1,occ_s0,code_reg,lip,separated,touching,seconds\n";

fn diag_tensor(diags: &[[f32; Defect::COUNT]]) -> Tensor {
    let flat: Vec<f32> = diags.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).view([diags.len() as i64, Defect::COUNT as i64])
}

struct Progress {
    tty: bool,
    every: usize,
    start: Instant,
    first: usize,
    end: usize,
    enabled: bool,
}

impl Progress {
    fn show(&self, done: usize, loss: f64) {
        if !self.enabled
            || (!self.tty && !(done - self.first).is_multiple_of(self.every) && done != self.end)
        {
            return;
        }
        let el = self.start.elapsed().as_secs_f64();
        let n = (done - self.first).max(1) as f64;
        let eta = el / n * (self.end - done) as f64;
        let line = format!(
            "train: step {done}/{}  loss {loss:.5}  {el:.0} s elapsed, ETA {eta:.0} s",
            self.end
        );
        let mut e = std::io::stderr().lock();
        let _ = if self.tty {
            write!(e, "\r{line}   ")
        } else {
            writeln!(e, "{line}")
        };
        if self.tty && done == self.end {
            let _ = writeln!(e);
        }
    }
}

/// Refuses to continue or fine-tune a model (config at `at`) that was
/// trained on other data or with another network than this run's.
fn check_same_run_inputs(
    c: &ModelConfig,
    this: &ModelConfig,
    at: &Path,
    opts: &TrainOptions,
) -> Result<()> {
    if c.data_fingerprint != this.data_fingerprint || c.subjects != this.subjects {
        return Err(Error::format(
            at,
            format!(
                "the model was trained on other data than {}",
                opts.data.display()
            ),
        ));
    }
    if c.network != opts.network {
        return Err(Error::format(
            at,
            format!(
                "the model's network (preset '{}') differs from the requested preset '{}'",
                c.preset, opts.network.preset
            ),
        ));
    }
    Ok(())
}

/// Runs (or resumes, or fine-tunes) a training run; see the module docs.
pub fn train(opts: &TrainOptions) -> Result<TrainReport> {
    opts.validate()?;
    let has_model = opts.out.join(checkpoint::CONFIG_FILE).is_file();
    if has_model && !opts.resume {
        return Err(Error::Invalid(format!(
            "{} already holds a model: pass resume (--resume) to continue it, or choose another output",
            opts.out.display()
        )));
    }
    if !has_model
        && opts.out.exists()
        && std::fs::read_dir(&opts.out).map_or(true, |mut d| d.next().is_some())
    {
        return Err(Error::Invalid(format!(
            "{} exists and is not a model directory (no {}): not writing a model there",
            opts.out.display(),
            checkpoint::CONFIG_FILE
        )));
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    tch::set_num_threads(threads as i32);
    let cache = opts
        .cache
        .clone()
        .unwrap_or_else(|| opts.data.join(".cache"));
    let cohort = load_cohort(&opts.data, &cache, opts.progress)?;
    let n = cohort.subjects.len();
    let settings = opts.train.clone();
    let (structures, diagnosis_order) = ModelConfig::orders();
    let mut config = ModelConfig {
        format_version: checkpoint::FORMAT_VERSION,
        preset: opts.network.preset.clone(),
        network: opts.network.clone(),
        structures,
        diagnosis_order,
        mapping: cohort.mapping,
        data_fingerprint: cohort.fingerprint.clone(),
        subjects: cohort.subjects.iter().map(|s| s.name.clone()).collect(),
        diagnoses: cohort
            .subjects
            .iter()
            .map(|s| s.diagnosis.to_string())
            .collect(),
        train: settings.clone(),
        command_line: opts.command_line.clone(),
        seed: opts.train.seed,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        tch_version: checkpoint::TCH_VERSION.to_string(),
        step: 0,
        adam_steps: [0; 3],
        init_from: None,
    };
    let resumable = opts.resume && has_model;
    // A fine-tune's parent: checked and recorded always, its weights loaded
    // only when the run starts (a resumed fine-tune has its own).
    let parent = match &opts.init_from {
        Some(dir) => {
            let c = checkpoint::read_config(dir)?;
            check_same_run_inputs(&c, &config, &dir.join(checkpoint::CONFIG_FILE), opts)?;
            config.init_from = Some(checkpoint::InitFrom::of(dir, &c));
            if resumable {
                None
            } else {
                Some(checkpoint::load(dir)?)
            }
        }
        None => None,
    };
    let (vs, model, z_s, z_ds, mut adam, mut log, start_step) = if resumable {
        let loaded = checkpoint::load(&opts.out)?;
        let c = &loaded.config;
        let at = opts.out.join(checkpoint::CONFIG_FILE);
        check_same_run_inputs(c, &config, &at, opts)?;
        if c.init_from != config.init_from {
            return Err(Error::format(
                &at,
                "the checkpoint was initialised from another model than --init-from names",
            ));
        }
        if c.train != settings {
            return Err(Error::format(
                &at,
                format!(
                    "the checkpoint's training settings {:?} differ from the requested {:?}",
                    c.train, settings
                ),
            ));
        }
        let moments = loaded.optimizer.as_ref().ok_or_else(|| {
            Error::format(
                &opts.out,
                format!(
                    "{} is missing: cannot resume exactly",
                    checkpoint::OPTIMIZER_FILE
                ),
            )
        })?;
        let mut adam = Adam::new(loaded.vs.variables());
        adam.restore(moments, c.adam_steps)?;
        let step = c.step;
        let mut log = String::from(LOG_HEADER);
        for line in loaded.log.lines().skip(1) {
            let keep = line.split(',').nth(1) == Some("pretrain")
                || line
                    .split(',')
                    .next()
                    .and_then(|s| s.parse::<usize>().ok())
                    .is_some_and(|s| s < step);
            if keep {
                log.push_str(line);
                log.push('\n');
            }
        }
        if opts.progress {
            eprintln!("train: resuming {} at step {step}", opts.out.display());
        }
        (
            loaded.vs,
            loaded.model,
            loaded.z_s,
            loaded.z_ds,
            adam,
            log,
            step,
        )
    } else if let Some(p) = parent {
        if opts.progress {
            eprintln!(
                "train: fine-tuning from {}",
                opts.init_from.as_ref().unwrap().display()
            );
        }
        let adam = Adam::new(p.vs.variables());
        (
            p.vs,
            p.model,
            p.z_s,
            p.z_ds,
            adam,
            String::from(LOG_HEADER),
            0,
        )
    } else {
        if opts.resume && opts.progress {
            eprintln!(
                "train: no checkpoint in {}, starting afresh",
                opts.out.display()
            );
        }
        let (vs, model, z_s, z_ds) = {
            // torch's generator is global: hold the lock while it draws the
            // initial weights, so that concurrent runs in one process
            // (tests) cannot interleave their draws.
            let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            tch::manual_seed(opts.train.seed as i64);
            checkpoint::build(&opts.network, n)?
        };
        tch::no_grad(|| {
            for (slot, z) in [&z_s, &z_ds].into_iter().enumerate() {
                let mut rng = step_rng(opts.train.seed, "codes", 0, slot);
                let v: Vec<f32> = (0..z.numel())
                    .map(|_| (rng.sample::<f64, _>(StandardNormal) * CODE_INIT_STD) as f32)
                    .collect();
                z.shallow_clone()
                    .copy_(&Tensor::from_slice(&v).view(z.size().as_slice()));
            }
        });
        let mut log = String::from(LOG_HEADER);
        pretrain(&model, &vs, &cohort, opts, &mut log);
        let adam = Adam::new(vs.variables());
        (vs, model, z_s, z_ds, adam, log, 0)
    };
    let end = opts
        .stop_after
        .unwrap_or(opts.train.steps)
        .min(opts.train.steps);
    let diags: Vec<[f32; Defect::COUNT]> = cohort
        .subjects
        .iter()
        .map(|s| s.diagnosis.vector())
        .collect();
    let draw_list = padded_subject_list(opts.train.seed, &diags, opts.train.pad_per_type);
    let progress = Progress {
        tty: std::io::stderr().is_terminal(),
        every: ((end.saturating_sub(start_step)) / 50).max(1),
        start: Instant::now(),
        first: start_step,
        end,
        enabled: opts.progress,
    };
    let touching_kept = match opts.train.touching_pairs {
        TouchingPairs::All => None,
        TouchingPairs::Varying => {
            let keep = contacts::varying_pairs(cohort.subjects.iter().map(|s| &s.contacts));
            let v: Vec<f32> = keep.iter().flatten().copied().collect();
            Some(Tensor::from_slice(&v).view([1, Structure::COUNT as i64, Structure::COUNT as i64]))
        }
    };
    let mut losses = Vec::new();
    let run_start = Instant::now();
    let save = |step: usize, adam: &Adam, log: &str, config: &mut ModelConfig| -> Result<()> {
        config.step = step;
        config.adam_steps = adam.steps;
        checkpoint::save(&opts.out, &vs, config, &adam.state(), log)?;
        if let Some(extra) = &opts.log {
            crate::fsutil::write_atomic(extra, log.as_bytes())?;
        }
        Ok(())
    };
    for step in start_step..end {
        let t0 = Instant::now();
        let phase = Phase::of(step, opts.train.alter_period, opts.train.joint_after);
        let lr = learning_rate(opts.train.lr, step, opts.train.steps);
        let idx = batch_indices(opts.train.seed, step, &draw_list, opts.train.batch);
        let chosen: Vec<&Subject> = idx.iter().map(|&i| &cohort.subjects[i]).collect();
        let (p, occ) = batch_tensors(
            &chosen,
            &cohort.mapping,
            opts.train.points,
            opts.train.uniform_points(opts.train.points),
            opts.train.seed,
            "points",
            step,
        );
        let diag = diag_tensor(&idx.iter().map(|&i| diags[i]).collect::<Vec<_>>());
        let it = Tensor::from_slice(&idx.iter().map(|&i| i as i64).collect::<Vec<_>>());
        adam.set_trainable(phase.groups());
        let zs_b = z_s.index_select(0, &it);
        let zds_b = z_ds.index_select(0, &it);
        let (separated, mut touching) =
            mask_tensors(&chosen.iter().map(|s| &s.contacts).collect::<Vec<_>>());
        if let Some(keep) = &touching_kept {
            touching *= keep;
        }
        let contact = ContactBatch {
            weights: [opts.train.separated_weight, opts.train.touching_weight],
            separated,
            touching,
            h: CONTACT_PROBE_MM / cohort.mapping.half_extent_mm,
        };
        let (total, terms) = training_loss(
            &model,
            &p,
            &occ,
            &diag,
            &zs_b,
            &zds_b,
            opts.train.lipschitz_weight,
            Some(&contact),
        );
        if !terms.loss.is_finite() {
            return Err(Error::Invalid(format!(
                "training diverged at step {step}: loss {}",
                terms.loss
            )));
        }
        adam.zero_grad();
        total.backward();
        adam.step(phase.groups(), lr);
        let secs = t0.elapsed().as_secs_f64();
        log.push_str(&format!(
            "{step},{},{lr:e},{:e},{:e},{:e},{:e},{:e},{},{},{secs:.4}\n",
            phase.name(),
            terms.loss,
            terms.occ_s1,
            terms.occ_s0,
            terms.code_reg,
            terms.lip,
            optional(terms.separated),
            optional(terms.touching)
        ));
        losses.push(terms);
        let done = step + 1;
        progress.show(done, terms.loss);
        if done.is_multiple_of(opts.checkpoint_every) || done == end {
            save(done, &adam, &log, &mut config)?;
        }
    }
    if start_step >= end {
        // Nothing left to do: make sure the directory exists and is current.
        if !opts.out.join(checkpoint::CONFIG_FILE).is_file() {
            save(start_step, &adam, &log, &mut config)?;
        }
    }
    let ran = end.saturating_sub(start_step);
    Ok(TrainReport {
        step: end.max(start_step),
        resumed_from: resumable.then_some(start_step),
        losses,
        seconds_per_step: if ran > 0 {
            run_start.elapsed().as_secs_f64() / ran as f64
        } else {
            0.0
        },
    })
}

/// A log field: the value, or empty when it was not computed.
fn optional(x: Option<f64>) -> String {
    x.map_or(String::new(), |x| format!("{x:e}"))
}

/// Pretraining of the type network (see the module docs).
fn pretrain(
    model: &Sdf4chd,
    vs: &tch::nn::VarStore,
    cohort: &Cohort,
    opts: &TrainOptions,
    log: &mut String,
) {
    if opts.train.pretrain_steps == 0 || !model.cfg.has_template() {
        // The DeepSDFs have no type network to pretrain: their decoder
        // needs a shape code.
        return;
    }
    let template = cohort
        .subjects
        .iter()
        .find(|s| s.diagnosis.is_normal())
        .unwrap_or(&cohort.subjects[0]);
    if opts.progress {
        eprintln!(
            "train: pretraining the type network on {} ({} iterations)",
            template.name, opts.train.pretrain_steps
        );
    }
    let mut adam = Adam::new(
        vs.variables()
            .into_iter()
            .filter(|(k, _)| group_of(k) == Some(0)),
    );
    for it in 0..opts.train.pretrain_steps {
        let t0 = Instant::now();
        let (p, occ) = batch_tensors(
            &[template],
            &cohort.mapping,
            opts.train.points,
            opts.train.uniform_points(opts.train.points),
            opts.train.seed,
            "pretrain-points",
            it,
        );
        let mut rng = step_rng(opts.train.seed, "pretrain-type", it, 0);
        let d: [f32; Defect::COUNT] =
            std::array::from_fn(|_| if rng.gen_bool(0.5) { 1.0 } else { 0.0 });
        let pred = model.type_template(&p, &diag_tensor(&[d]));
        let loss = ((&pred - &occ).square() * (&occ + 1.0)).mean(Kind::Float);
        adam.zero_grad();
        loss.backward();
        adam.step([true, false, false], opts.train.lr);
        let l = loss.double_value(&[]);
        log.push_str(&format!(
            "{it},pretrain,{:e},{l:e},,{l:e},,,,,{:.4}\n",
            opts.train.lr,
            t0.elapsed().as_secs_f64()
        ));
    }
}
