//! `chdmesh cohort SWEEP.toml` and `chdmesh cohort merge SWEEP.toml`: thin
//! layers over [`crate::cohort`].

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use crate::cohort::{self, manifest, Shard, SweepConfig};

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CohortArgs {
    #[command(subcommand)]
    pub merge: Option<CohortSub>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Args)]
pub struct RunArgs {
    /// Sweep config (TOML; see scripts/sweep-example.toml).
    pub config: Option<PathBuf>,
    /// Run shard I of N only (0-based, e.g. --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT);
    /// join the shards with `chdmesh cohort merge`.
    #[arg(long)]
    pub shard: Option<Shard>,
    /// Subjects generated at once (overrides the config's `threads`; 0 = one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder (overrides the config's `out`).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum CohortSub {
    /// Join the shard manifests of a sweep into manifest.{json,csv} (and the contact sheet).
    Merge {
        config: PathBuf,
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
}

fn load(config: &std::path::Path, out: Option<PathBuf>) -> Result<SweepConfig> {
    let mut cfg = SweepConfig::load(config)?;
    if let Some(o) = out {
        cfg.out = o;
    }
    Ok(cfg)
}

fn summary(m: &cohort::Manifest, out: &std::path::Path) -> ExitCode {
    out!("{}", manifest::type_table(&m.rows));
    let failed = m.failed();
    for r in m.rows.iter().filter(|r| !r.passed) {
        outln!("FAIL {}: {}", r.subject, r.failures.join("; "));
    }
    outln!(
        "{} subjects: {} passed the gates, {failed} failed; manifest {}/manifest*.{{csv,json}}, report.md",
        m.rows.len(),
        m.rows.len() - failed,
        out.display()
    );
    if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    }
}

pub fn run_cohort(a: CohortArgs) -> Result<ExitCode> {
    if let Some(CohortSub::Merge { config, out }) = a.merge {
        let cfg = load(&config, out)?;
        let (m, sheet) = cohort::merge(&cfg)
            .with_context(|| format!("merging the shards of {}", config.display()))?;
        if let Some(p) = sheet {
            outln!("contact sheet: {}", p.display());
        }
        return Ok(summary(&m, &cfg.out));
    }
    let config = a.run.config.context(
        "name a sweep config: chdmesh cohort SWEEP.toml (or chdmesh cohort merge SWEEP.toml)",
    )?;
    let mut cfg = load(&config, a.run.out)?;
    if let Some(t) = a.run.threads {
        cfg.threads = t;
    }
    let shard = a.run.shard;
    let progress = crate::cli::progress_printer("cohort");
    let r = cohort::run_sweep(&cfg, shard, &progress)
        .with_context(|| format!("sweep {}", config.display()))?;
    let n = r.generated.max(1) as f64;
    outln!(
        "generated {} subjects ({} already finished) with {} workers x {} torch threads: templates {:.1} s, subjects {:.1} s ({:.1} subjects/min)",
        r.generated,
        r.resumed,
        r.workers,
        r.torch_threads,
        r.template_s,
        r.subjects_s,
        60.0 * n / r.subjects_s.max(1e-9)
    );
    if let Some(p) = &r.contact_sheet {
        outln!("contact sheet: {}", p.display());
    }
    Ok(summary(&r.manifest, &cfg.out))
}
