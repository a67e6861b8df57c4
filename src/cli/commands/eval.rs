//! `chdmesh eval` and `chdmesh compare`: thin layers over
//! [`crate::model::eval`] and [`crate::model::compare`].

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use crate::labelmap::dataset::Split;
use crate::model::compare::{self, EvalSettings};
use crate::model::eval::EvalSets;
use crate::model::fit::FitOptions;

/// What `eval` and `compare` share: the data, the split and the fit.
#[derive(Args, Clone)]
pub struct EvalSettingsArgs {
    /// Cohort folder (labels/, diagnosis.csv) the model was trained on.
    #[arg(long)]
    pub data: PathBuf,
    /// Split whose subjects are fitted (unseen).
    #[arg(long, default_value = "test")]
    pub split: Split,
    /// Evaluate every K-th voxel per axis of each subject's grid.
    #[arg(long, default_value_t = 2)]
    pub grid_step: usize,
    #[arg(long, default_value_t = 260)]
    pub fit_iterations: usize,
    #[arg(long, default_value_t = 32768)]
    pub fit_points: usize,
    /// Nodes per axis of the fitted codes (4 or 8).
    #[arg(long, default_value_t = 4)]
    pub code_res: i64,
    /// At most N subjects of each set.
    #[arg(long)]
    pub max_subjects: Option<usize>,
    /// Evaluate both sets, only the seen ones (training codes, no fitting: the
    /// quick check of a model), or only the unseen ones.
    #[arg(long, default_value = "both")]
    pub sets: EvalSets,
    /// Score each structure's largest connected component of the reconstructions
    /// only (the paper's post-processing of islands; default: the raw argmax).
    #[arg(long)]
    pub largest_component: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Unseen subjects fitted at once, each on one thread (0 = one per
    /// core); the figures are the same for any number.
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
}

impl EvalSettingsArgs {
    /// The settings, their fit options checked before any work.
    fn settings(&self) -> Result<EvalSettings> {
        let s = EvalSettings {
            data: self.data.clone(),
            split: self.split,
            grid_step: self.grid_step,
            fit: FitOptions {
                iterations: self.fit_iterations,
                points: self.fit_points,
                code_res: self.code_res,
                seed: self.seed,
                ..Default::default()
            },
            max_subjects: self.max_subjects,
            sets: self.sets,
            largest_component: self.largest_component,
            workers: self.workers,
        };
        s.fit.check()?;
        Ok(s)
    }
}

#[derive(Args)]
pub struct EvalArgs {
    /// Model directory written by `chdmesh train`.
    #[arg(long)]
    pub model: PathBuf,
    #[command(flatten)]
    pub settings: EvalSettingsArgs,
    /// Summary JSON ({"seen": {"WH": {"mean", "std"}, ..}, "unseen": ..}); per-subject
    /// rows go to the same name with .csv, the paper-shaped table with .md.
    #[arg(long)]
    pub json: PathBuf,
}

#[derive(Args)]
pub struct CompareArgs {
    /// Model directories (SDF4CHD and baselines), evaluated in this order.
    #[arg(long, num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    #[command(flatten)]
    pub settings: EvalSettingsArgs,
    /// Output folder: compare.md, compare.json and each model's eval
    /// (<name>/eval.json, .csv, .md).
    #[arg(short = 'o', long, default_value = "compare")]
    pub out: PathBuf,
    /// Reuse a model's <name>/eval.json when it was made from the same weights
    /// and config, data, split, grid and fit settings (an interrupted compare
    /// continues; models may be evaluated apart with `eval --json OUT/<name>/eval.json`).
    #[arg(long)]
    pub reuse: bool,
}

pub fn run_eval(a: EvalArgs) -> Result<ExitCode> {
    let clock = Instant::now();
    // Made before the (long) evaluation, so that a bad path fails at once.
    if let Some(dir) = a.json.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    }
    let e = compare::evaluate_model(&a.model, &a.settings.settings()?, Some(&a.json))?;
    out!("{}", compare::write_eval(&a.json, &e)?);
    outln!(
        "{} subjects in {:.0} s; wrote {} (.csv, .md)",
        e.rows.len(),
        clock.elapsed().as_secs_f64(),
        a.json.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `chdmesh compare`: see [`compare::compare`].
pub fn run_compare(a: CompareArgs) -> Result<ExitCode> {
    let clock = Instant::now();
    let (md, done) = compare::compare(&a.models, &a.settings.settings()?, &a.out, a.reuse)?;
    out!("{md}");
    outln!(
        "{} models in {:.0} s; wrote {}/compare.md, compare.json",
        done.len(),
        clock.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
