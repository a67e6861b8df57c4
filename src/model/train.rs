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
//!    weights default to [`W_SEPARATED_SMALL`](crate::model::settings::W_SEPARATED_SMALL),
//!    [`W_TOUCHING_SMALL`](crate::model::settings::W_TOUCHING_SMALL) for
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

use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use tch::{Kind, Tensor};

use crate::base::anatomy::{CubeMapping, Defect, Diagnosis, LabelConvention, Structure};
use crate::base::rng::step_rng;
use crate::labelmap::dataset::{cohort_mapping, foreground_box, CohortDir, CohortRow, Split};
use crate::labelmap::{nifti, LabelMap};
use crate::model::checkpoint::{self, LoadedModel, ModelConfig};
use crate::model::config::NetworkConfig;
use crate::model::contacts::{
    self, mask_tensors, subject_contacts, ContactMasks, CONTACT_PROBE_MM,
};
use crate::model::network::Sdf4chd;
use crate::model::optim::{group_of, Adam};
use crate::model::samples::{prepare_cached, sample_points_mixed, SubjectSamples, CHANNELS};
use crate::model::settings::{
    learning_rate, Phase, TouchingPairs, TrainSettings, CODE_INIT_STD, W_CODE, W_OCC,
};
use crate::{Error, Result};

static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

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
        Ok(TrainOptions {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            train: TrainSettings::defaults_for(&network),
            network,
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
        self.train.validate()?;
        if self.checkpoint_every == 0 {
            return Err(Error::Invalid("checkpoint_every must be positive".into()));
        }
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
    let folder = CohortDir::new(data);
    let mut rows: Vec<CohortRow> = folder
        .read_table()?
        .into_iter()
        .filter(|r| r.split == Some(Split::Train))
        .collect();
    if rows.is_empty() {
        return Err(Error::Invalid(format!(
            "no training subjects in {}",
            folder.table_path().display()
        )));
    }
    rows.sort_by(|a, b| a.subject.cmp(&b.subject));
    if let Some(w) = rows.windows(2).find(|w| w[0].subject == w[1].subject) {
        return Err(Error::format(
            &folder.table_path(),
            format!("subject '{}' is listed twice", w[0].subject),
        ));
    }
    let mut subjects = Vec::with_capacity(rows.len());
    let mut boxes = Vec::with_capacity(rows.len());
    let mut lines = String::new();
    let start = Instant::now();
    let total = rows.len();
    for (i, row) in rows.into_iter().enumerate() {
        let file = folder.label_path(&row.subject);
        let map = read_training_map(&file)?;
        let bytes = std::fs::read(&file).map_err(|e| Error::io(&file, e))?;
        lines.push_str(&format!(
            "{}\t{}\t{:?}\n",
            row.subject,
            sha256_hex(&bytes),
            row.diagnosis.vector()
        ));
        boxes.push(foreground_box(&map).expect("all structures present"));
        let mut samples = prepare_cached(&file, &map, cache)?;
        samples.drop_distance_fields();
        subjects.push(Subject {
            name: row.subject,
            diagnosis: row.diagnosis,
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

/// A training subject's label map: all seven structures must be there.
fn read_training_map(file: &Path) -> Result<LabelMap> {
    let map = nifti::read_label_map(file, LabelConvention::ImageChd)?;
    let counts = map.label_counts();
    if let Some(s) = Structure::ALL
        .iter()
        .find(|s| counts[s.label() as usize] == 0)
    {
        return Err(Error::format(
            file,
            format!(
                "structure {} ({}, label {}) is missing: training needs all seven",
                s.name(),
                s.long_name(),
                s.label()
            ),
        ));
    }
    Ok(map)
}

/// A subject's sampled points and their occupancy targets.
type SampledPoints = (Vec<[f32; 3]>, Vec<[f32; CHANNELS]>);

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
    let parts: Vec<SampledPoints> = subjects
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

/// A batch's network inputs and targets: points `[B, N, 3]`, occupancy
/// targets `[B, N, 7]`, diagnosis vectors `[B, 6]` and the batch's codes.
pub struct Batch<'a> {
    pub p: &'a Tensor,
    pub occ: &'a Tensor,
    pub diag: &'a Tensor,
    pub z_s: &'a Tensor,
    pub z_ds: &'a Tensor,
}

/// The training loss for a batch (see the module docs); returns the total
/// (a graph) and the terms.
pub fn training_loss(
    model: &Sdf4chd,
    batch: &Batch,
    w_lip: f64,
    contact: Option<&ContactBatch>,
) -> (Tensor, StepLoss) {
    let Batch {
        p,
        occ,
        diag,
        z_s,
        z_ds,
    } = *batch;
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
    let has_model = check_output(opts)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    tch::set_num_threads(threads as i32);
    let cache = opts
        .cache
        .clone()
        .unwrap_or_else(|| opts.data.join(".cache"));
    let cohort = load_cohort(&opts.data, &cache, opts.progress)?;
    let mut config = new_config(opts, &cohort);
    let start = Start::choose(opts, has_model, &mut config)?;
    let resumed = matches!(start, Start::Resume);
    let mut state = start.state(opts, &config, &cohort)?;
    let start_step = state.step;
    let end = opts
        .stop_after
        .unwrap_or(opts.train.steps)
        .min(opts.train.steps);
    let run = RunData::new(opts, &cohort);
    let progress = Progress {
        tty: std::io::stderr().is_terminal(),
        every: ((end.saturating_sub(start_step)) / 50).max(1),
        start: Instant::now(),
        first: start_step,
        end,
        enabled: opts.progress,
    };
    let mut losses = Vec::new();
    let run_start = Instant::now();
    for step in start_step..end {
        let terms = main_step(opts, &cohort, &run, &mut state, step)?;
        losses.push(terms);
        let done = step + 1;
        progress.show(done, terms.loss);
        if done.is_multiple_of(opts.checkpoint_every) || done == end {
            state.save(opts, done, &mut config)?;
        }
    }
    if start_step >= end && !opts.out.join(checkpoint::CONFIG_FILE).is_file() {
        // Nothing left to do: make sure the directory exists and is current.
        state.save(opts, start_step, &mut config)?;
    }
    let ran = end.saturating_sub(start_step);
    Ok(TrainReport {
        step: end.max(start_step),
        resumed_from: resumed.then_some(start_step),
        losses,
        seconds_per_step: if ran > 0 {
            run_start.elapsed().as_secs_f64() / ran as f64
        } else {
            0.0
        },
    })
}

/// Whether `opts.out` holds a model; refuses a model without `resume` and
/// a folder that holds something else.
fn check_output(opts: &TrainOptions) -> Result<bool> {
    let has_model = opts.out.join(checkpoint::CONFIG_FILE).is_file();
    if has_model && !opts.resume {
        return Err(Error::Invalid(format!(
            "{} already holds a model: pass `resume` to continue it, or choose another output",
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
    Ok(has_model)
}

/// The config of this run (before any step).
fn new_config(opts: &TrainOptions, cohort: &Cohort) -> ModelConfig {
    let (structures, diagnosis_order) = ModelConfig::orders();
    ModelConfig {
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
        train: opts.train.clone(),
        command_line: opts.command_line.clone(),
        seed: opts.train.seed,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        tch_version: checkpoint::TCH_VERSION.to_string(),
        step: 0,
        adam_steps: [0; 3],
        init_from: None,
    }
}

/// Where a run's weights, codes and moments come from.
enum Start {
    /// A fresh initialisation and pretraining.
    Fresh,
    /// The checkpoint in `opts.out`, moments included.
    Resume,
    /// The parent model of `--init-from` (its weights and codes, fresh Adam).
    FineTune(Box<LoadedModel>),
}

impl Start {
    /// Chooses the start; a fine-tune's parent is checked and recorded in
    /// `config` always, its weights loaded only when the run starts (a
    /// resumed fine-tune has its own).
    fn choose(opts: &TrainOptions, has_model: bool, config: &mut ModelConfig) -> Result<Start> {
        let resumable = opts.resume && has_model;
        if let Some(dir) = &opts.init_from {
            let c = checkpoint::read_config(dir)?;
            check_same_run_inputs(&c, config, &dir.join(checkpoint::CONFIG_FILE), opts)?;
            config.init_from = Some(checkpoint::InitFrom::of(dir, &c));
            if !resumable {
                return Ok(Start::FineTune(Box::new(checkpoint::load(dir)?)));
            }
        }
        if resumable {
            Ok(Start::Resume)
        } else {
            if opts.resume && opts.progress {
                eprintln!(
                    "train: no checkpoint in {}, starting afresh",
                    opts.out.display()
                );
            }
            Ok(Start::Fresh)
        }
    }

    fn state(self, opts: &TrainOptions, config: &ModelConfig, cohort: &Cohort) -> Result<State> {
        match self {
            Start::Resume => resume_state(opts, config),
            Start::FineTune(parent) => {
                if opts.progress {
                    let from = opts.init_from.as_ref().expect("a fine-tune has a parent");
                    eprintln!("train: fine-tuning from {}", from.display());
                }
                let p = *parent;
                Ok(State {
                    adam: Adam::new(p.vs.variables()),
                    vs: p.vs,
                    model: p.model,
                    z_s: p.z_s,
                    z_ds: p.z_ds,
                    log: String::from(LOG_HEADER),
                    step: 0,
                })
            }
            Start::Fresh => fresh_state(opts, cohort),
        }
    }
}

/// What the steps change: weights, codes, moments, the log and the step.
struct State {
    vs: tch::nn::VarStore,
    model: Sdf4chd,
    z_s: Tensor,
    z_ds: Tensor,
    adam: Adam,
    log: String,
    step: usize,
}

impl State {
    /// Writes the checkpoint of `step` (and the extra log copy).
    fn save(&self, opts: &TrainOptions, step: usize, config: &mut ModelConfig) -> Result<()> {
        config.step = step;
        config.adam_steps = self.adam.steps;
        checkpoint::save(&opts.out, &self.vs, config, &self.adam.state(), &self.log)?;
        if let Some(extra) = &opts.log {
            crate::base::fsutil::write_atomic(extra, self.log.as_bytes())?;
        }
        Ok(())
    }
}

/// The checkpoint in `opts.out`, checked to continue this very run.
fn resume_state(opts: &TrainOptions, config: &ModelConfig) -> Result<State> {
    let loaded = checkpoint::load(&opts.out)?;
    let c = &loaded.config;
    let at = opts.out.join(checkpoint::CONFIG_FILE);
    check_same_run_inputs(c, config, &at, opts)?;
    if c.init_from != config.init_from {
        return Err(Error::format(
            &at,
            "the checkpoint was initialised from another model than `init_from` names",
        ));
    }
    if c.train != opts.train {
        return Err(Error::format(
            &at,
            format!(
                "the checkpoint's training settings {:?} differ from the requested {:?}",
                c.train, opts.train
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
    let log = log_before(&loaded.log, step);
    if opts.progress {
        eprintln!("train: resuming {} at step {step}", opts.out.display());
    }
    Ok(State {
        vs: loaded.vs,
        model: loaded.model,
        z_s: loaded.z_s,
        z_ds: loaded.z_ds,
        adam,
        log,
        step,
    })
}

/// The pretraining rows and the main-step rows before `step` of a log.
fn log_before(saved: &str, step: usize) -> String {
    let mut log = String::from(LOG_HEADER);
    for line in saved.lines().skip(1) {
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
    log
}

/// A fresh initialisation (seeded), then the type network's pretraining.
fn fresh_state(opts: &TrainOptions, cohort: &Cohort) -> Result<State> {
    let (vs, model, z_s, z_ds) = {
        // torch's generator is global: hold the lock while it draws the
        // initial weights, so that concurrent runs in one process
        // (tests) cannot interleave their draws.
        let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(opts.train.seed as i64);
        checkpoint::build(&opts.network, cohort.subjects.len())?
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
    pretrain(&model, &vs, cohort, opts, &mut log);
    let adam = Adam::new(vs.variables());
    Ok(State {
        vs,
        model,
        z_s,
        z_ds,
        adam,
        log,
        step: 0,
    })
}

/// What every main step reads: the subjects' diagnosis vectors, the padded
/// list batches are drawn from, and the touching pairs kept.
struct RunData {
    diags: Vec<[f32; Defect::COUNT]>,
    draw_list: Vec<usize>,
    touching_kept: Option<Tensor>,
}

impl RunData {
    fn new(opts: &TrainOptions, cohort: &Cohort) -> RunData {
        let diags: Vec<[f32; Defect::COUNT]> = cohort
            .subjects
            .iter()
            .map(|s| s.diagnosis.vector())
            .collect();
        let draw_list = padded_subject_list(opts.train.seed, &diags, opts.train.pad_per_type);
        let touching_kept = match opts.train.touching_pairs {
            TouchingPairs::All => None,
            TouchingPairs::Varying => {
                let keep = contacts::varying_pairs(cohort.subjects.iter().map(|s| &s.contacts));
                let v: Vec<f32> = keep.iter().flatten().copied().collect();
                let n = Structure::COUNT as i64;
                Some(Tensor::from_slice(&v).view([1, n, n]))
            }
        };
        RunData {
            diags,
            draw_list,
            touching_kept,
        }
    }
}

/// Main step `step`: draws its batch, computes the loss, steps Adam and
/// appends the log row.
fn main_step(
    opts: &TrainOptions,
    cohort: &Cohort,
    run: &RunData,
    state: &mut State,
    step: usize,
) -> Result<StepLoss> {
    let t0 = Instant::now();
    let settings = &opts.train;
    let phase = Phase::of(step, settings.alter_period, settings.joint_after);
    let lr = learning_rate(settings.lr, step, settings.steps);
    let idx = batch_indices(settings.seed, step, &run.draw_list, settings.batch);
    let chosen: Vec<&Subject> = idx.iter().map(|&i| &cohort.subjects[i]).collect();
    let (p, occ) = batch_tensors(
        &chosen,
        &cohort.mapping,
        settings.points,
        settings.uniform_points(settings.points),
        settings.seed,
        "points",
        step,
    );
    let diag = diag_tensor(&idx.iter().map(|&i| run.diags[i]).collect::<Vec<_>>());
    let it = Tensor::from_slice(&idx.iter().map(|&i| i as i64).collect::<Vec<_>>());
    state.adam.set_trainable(phase.groups());
    let zs_b = state.z_s.index_select(0, &it);
    let zds_b = state.z_ds.index_select(0, &it);
    let contact = contact_batch(settings, cohort, run, &chosen);
    let batch = Batch {
        p: &p,
        occ: &occ,
        diag: &diag,
        z_s: &zs_b,
        z_ds: &zds_b,
    };
    let (total, terms) = training_loss(
        &state.model,
        &batch,
        settings.lipschitz_weight,
        Some(&contact),
    );
    if !terms.loss.is_finite() {
        return Err(Error::Invalid(format!(
            "training diverged at step {step}: loss {}",
            terms.loss
        )));
    }
    state.adam.zero_grad();
    total.backward();
    state.adam.step(phase.groups(), lr);
    let secs = t0.elapsed().as_secs_f64();
    state.log.push_str(&log_row(step, phase, lr, &terms, secs));
    Ok(terms)
}

/// The contact-term inputs of a batch.
fn contact_batch(
    settings: &TrainSettings,
    cohort: &Cohort,
    run: &RunData,
    chosen: &[&Subject],
) -> ContactBatch {
    let (separated, mut touching) =
        mask_tensors(&chosen.iter().map(|s| &s.contacts).collect::<Vec<_>>());
    if let Some(keep) = &run.touching_kept {
        touching *= keep;
    }
    ContactBatch {
        weights: [settings.separated_weight, settings.touching_weight],
        separated,
        touching,
        h: CONTACT_PROBE_MM / cohort.mapping.half_extent_mm,
    }
}

/// One main-step row of `train_log.csv` ([`LOG_HEADER`]).
fn log_row(step: usize, phase: Phase, lr: f64, terms: &StepLoss, secs: f64) -> String {
    format!(
        "{step},{},{lr:e},{:e},{:e},{:e},{:e},{:e},{},{},{secs:.4}\n",
        phase.name(),
        terms.loss,
        terms.occ_s1,
        terms.occ_s0,
        terms.code_reg,
        terms.lip,
        optional(terms.separated),
        optional(terms.touching)
    )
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
