//! `chdmesh sample`: implicit sampling (see [`crate::generate::implicit`])
//! of several types, each subject's label map read by `diagnose`; one
//! consistency table per type. Works for every architecture, so the
//! DeepSDF baselines and SDF4CHD can be compared on equal terms.

use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use crate::base::anatomy::Diagnosis;
use crate::generate::flow::CodeSource;
use crate::generate::implicit;
use crate::model::checkpoint;

#[derive(Args)]
pub struct SampleArgs {
    /// Model directory written by `chdmesh train` (any architecture).
    #[arg(long)]
    pub model: PathBuf,
    /// CHD types, comma-separated (e.g. Normal,VSD,VSD+PuA).
    #[arg(long, value_delimiter = ',', required = true)]
    pub types: Vec<Diagnosis>,
    /// Subjects per type.
    #[arg(long, default_value_t = 20)]
    pub n: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shape codes: training-stats, training-span or prior (as `generate`).
    #[arg(long, default_value = "training-stats")]
    pub code: CodeSource,
    #[arg(long, default_value_t = 1.0)]
    pub sigma: f64,
    /// Voxels per axis of the decoding grid over the model's cube.
    #[arg(long, default_value_t = 128)]
    pub size: usize,
    /// Also write every label map (<out>/<type>/<index>.nii.gz).
    #[arg(long)]
    pub write_maps: bool,
    /// Keep only each structure's largest connected component before
    /// `diagnose` (the rule the template stage applies before meshing, so
    /// that implicit samples and meshed cohorts are read alike).
    #[arg(long)]
    pub largest_component: bool,
    #[arg(short = 'o', long)]
    pub out: PathBuf,
}

pub fn run_sample(a: SampleArgs) -> Result<ExitCode> {
    crate::generate::check_subject_count(a.n.checked_mul(a.types.len()), "--n times --types")?;
    if !(16..=256).contains(&a.size) {
        bail!("--size must be between 16 and 256 (got {})", a.size);
    }
    if !a.code.is_sampled() {
        bail!(
            "--code must be training-stats, training-span or prior for sampling (got {})",
            a.code.describe()
        );
    }
    let code = a.code.clone().with_sigma(a.sigma);
    let m = checkpoint::load(&a.model)?;
    let clock = Instant::now();
    let run = implicit::SampleRun {
        types: a.types,
        n: a.n,
        seed: a.seed,
        code,
        size: a.size,
        largest_component: a.largest_component,
        write_maps: a.write_maps,
    };
    let md = implicit::sample_report(&m, &a.model, &run, &a.out, &|d, i, diagnosed| {
        eprintln!(
            "sample: {d} {i}: diagnosed {diagnosed} ({:.0} s)",
            clock.elapsed().as_secs_f64()
        )
    })?;
    out!("{md}");
    outln!(
        "wrote {}/samples.csv, samples.md in {:.0} s",
        a.out.display(),
        clock.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
