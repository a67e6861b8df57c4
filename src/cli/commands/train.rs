//! `chdmesh train` and `type-template`: training a model and drawing its type templates.

use crate::base::anatomy::{Diagnosis, LabelConvention};
use crate::labelmap::nifti;
use crate::model::settings;
use crate::picture::slices;
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Args)]
pub(crate) struct TrainArgs {
    /// Cohort folder: labels/<subject>.nii.gz (ImageCHD labels) and diagnosis.csv.
    #[arg(long)]
    data: PathBuf,
    /// Model directory to write (weights.safetensors, optimizer.safetensors, config.json, train_log.csv).
    #[arg(long)]
    out: PathBuf,
    /// Network preset: small (CPU-sized), paper (the reference's sizes), or small-displacement /
    /// paper-displacement (the Table 4 ablation: one predicted displacement instead of the flow).
    #[arg(long, default_value = "small",
          value_parser = clap::builder::PossibleValuesParser::new(crate::model::config::PRESETS))]
    preset: String,
    /// Total training steps (default: small 5000, paper 36000).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Shapes per step.
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Points per shape and step (default: small 4096, paper 16384).
    #[arg(long)]
    points: Option<usize>,
    /// Base learning rate, cosine-decayed to a tenth (default: small 5e-4, paper 1e-4).
    #[arg(long)]
    lr: Option<f64>,
    /// Pretraining iterations of the type network on a Normal subject.
    #[arg(long, default_value_t = 500)]
    pretrain_steps: usize,
    /// Steps per shape-only / type-only phase.
    #[arg(long, default_value_t = 100)]
    alter_period: usize,
    /// Oversample every CHD type to at least this many entries of the list
    /// batches are drawn from (the reference's pad_num; 1 = uniform over subjects).
    #[arg(long, default_value_t = settings::PAD_PER_TYPE)]
    pad_per_type: usize,
    /// Weight of the type decoder's Lipschitz-bound term (the reference's 1e-8).
    #[arg(long, default_value_t = settings::W_LIP)]
    lipschitz_weight: f64,
    /// Weight of the type-space term keeping pools that never touch in a
    /// subject apart in its type template (default: small presets 20, paper 0).
    #[arg(long)]
    separated_weight: Option<f64>,
    /// Weight of the type-space term making pools that touch in a subject
    /// meet in its type template (default: small presets 0.1, paper 0).
    #[arg(long)]
    touching_weight: Option<f64>,
    /// Pools the touching term covers: all touching pairs, or only those
    /// separated in some other subject (default: small presets varying,
    /// paper all).
    #[arg(long)]
    touching_pairs: Option<settings::TouchingPairs>,
    /// Share of each subject's points drawn uniformly over its grid (taken from the
    /// whole-grid quarter, at most 0.25; default 0, the reference's sampling): teaches
    /// the model that voxels far from every surface are empty (no detached islands).
    #[arg(long)]
    uniform_fraction: Option<f64>,
    /// First step of joint training (default: half of --steps).
    #[arg(long)]
    joint_after: Option<usize>,
    /// Write a checkpoint every K steps (and at the end).
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Continue from the checkpoint in --out (same data and settings).
    #[arg(long)]
    resume: bool,
    /// Fine-tune: start from this model's weights and training codes (same data and
    /// network; no pretraining, fresh optimiser, this run's schedule). The parent's
    /// recipe is kept in the new config.json under init_from.
    #[arg(long, value_name = "MODEL")]
    init_from: Option<PathBuf>,
    /// Stop after this many completed steps (a later --resume continues).
    #[arg(long)]
    stop_after: Option<usize>,
    /// Also write the loss log (CSV) here.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Distance-field cache folder (default: DATA/.cache).
    #[arg(long)]
    cache: Option<PathBuf>,
}

impl TrainArgs {
    /// The run's options: the preset's defaults, then every option given.
    fn options(self) -> Result<crate::model::train::TrainOptions> {
        let mut o = crate::model::train::TrainOptions::new(&self.data, &self.out, &self.preset)?;
        let t = &mut o.train;
        if let Some(s) = self.steps {
            t.steps = s;
            t.joint_after = s / 2;
        }
        t.joint_after = self.joint_after.unwrap_or(t.joint_after);
        t.points = self.points.unwrap_or(t.points);
        t.lr = self.lr.unwrap_or(t.lr);
        t.seed = self.seed;
        t.batch = self.batch;
        t.pretrain_steps = self.pretrain_steps;
        t.alter_period = self.alter_period;
        t.pad_per_type = self.pad_per_type;
        t.lipschitz_weight = self.lipschitz_weight;
        t.separated_weight = self.separated_weight.unwrap_or(t.separated_weight);
        t.touching_weight = self.touching_weight.unwrap_or(t.touching_weight);
        t.touching_pairs = self.touching_pairs.unwrap_or(t.touching_pairs);
        t.uniform_fraction = self.uniform_fraction.unwrap_or(t.uniform_fraction);
        o.checkpoint_every = self.checkpoint_every;
        o.resume = self.resume;
        o.init_from = self.init_from;
        o.stop_after = self.stop_after;
        o.log = self.log;
        o.cache = self.cache;
        Ok(o)
    }
}

pub(crate) fn run_train(a: TrainArgs) -> Result<ExitCode> {
    use crate::model::train;
    let out = a.out.clone();
    let o = a.options()?;
    let t = Instant::now();
    let r = train::train(&o)?;
    let last = r.losses.last().map_or(f64::NAN, |l| l.loss);
    outln!(
        "trained {} to step {} of {} ({} this run, {:.3} s/step, last loss {last:.5}) in {:.0} s",
        out.display(),
        r.step,
        o.train.steps,
        r.losses.len(),
        r.seconds_per_step,
        t.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub(crate) struct TypeTemplateArgs {
    /// Model directory written by `chdmesh train`.
    #[arg(long)]
    model: PathBuf,
    /// CHD type, e.g. Normal, VSD+PuA, or a 6-vector 0,1,0,0.5,0,0.
    #[arg(long = "type", value_name = "TYPE")]
    type_: Diagnosis,
    /// Output label map (.nii.gz, ImageCHD labels, mm affine).
    #[arg(long, short)]
    output: PathBuf,
    /// Grid size (voxels per axis) over the model's cube.
    #[arg(long, default_value_t = 96)]
    size: usize,
    /// Also write a preview PNG.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Keep only the largest 6-connected component of each structure (what
    /// the template stage meshes); the rest becomes background.
    #[arg(long)]
    largest_component: bool,
}

pub(crate) fn run_type_template(a: TypeTemplateArgs) -> Result<ExitCode> {
    use crate::model::{checkpoint, template};
    if !(8..=512).contains(&a.size) {
        bail!("--size must be between 8 and 512 (got {})", a.size);
    }
    let diagnosis = a.type_;
    let m = checkpoint::load(&a.model)?;
    m.model
        .require_template()
        .map_err(|e| crate::Error::format(&a.model, e.to_string()))?;
    let mut map =
        template::type_template_label_map(&m.model, &m.config.mapping, &diagnosis, a.size);
    if a.largest_component {
        crate::diagnose::keep_largest_components(&mut map);
    }
    nifti::write_label_map(&a.output, &map, LabelConvention::ImageChd)?;
    outln!(
        "wrote {} ({}^3, type template of {diagnosis})",
        a.output.display(),
        a.size
    );
    if let Some(png) = &a.preview {
        slices::write_preview(png, &map, &format!("type template: {diagnosis}"))?;
        outln!("wrote {}", png.display());
    }
    Ok(ExitCode::SUCCESS)
}
