//! `chdmesh sample`: implicit sampling (see [`crate::generate::implicit`])
//! of several types, each subject's label map read by `diagnose`; one
//! consistency table per type. Works for every architecture, so the
//! DeepSDF baselines and SDF4CHD can be compared on equal terms.

use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use crate::anatomy::{Diagnosis, LabelConvention};
use crate::generate::flow::CodeSource;
use crate::generate::implicit;
use crate::labelmap::nifti;
use crate::model::checkpoint;
use crate::topology;

#[derive(Args)]
pub struct SampleArgs {
    /// Model directory written by `chdmesh train` (any architecture).
    #[arg(long)]
    pub model: PathBuf,
    /// CHD types, comma-separated (e.g. Normal,VSD,VSD+PuA).
    #[arg(long, value_delimiter = ',', required = true)]
    pub types: Vec<String>,
    /// Subjects per type.
    #[arg(long, default_value_t = 20)]
    pub n: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shape codes: training-stats or prior (as `generate`).
    #[arg(long, default_value = "training-stats")]
    pub code: String,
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
    if !(16..=256).contains(&a.size) {
        bail!("--size must be between 16 and 256 (got {})", a.size);
    }
    let code = match a.code.parse::<CodeSource>()? {
        CodeSource::TrainingStats { .. } => CodeSource::TrainingStats { sigma: a.sigma },
        CodeSource::Prior { .. } => CodeSource::Prior { sigma: a.sigma },
        _ => bail!(
            "--code must be training-stats or prior for sampling (got {})",
            a.code
        ),
    };
    let types: Vec<Diagnosis> = a
        .types
        .iter()
        .map(|t| t.parse())
        .collect::<crate::Result<_>>()?;
    let m = checkpoint::load(&a.model)?;
    std::fs::create_dir_all(&a.out).map_err(|e| crate::Error::io(&a.out, e))?;
    let clock = Instant::now();
    let mut csv = String::from("type,index,diagnosed,consistent\n");
    let mut md = format!(
        "Implicit samples of {} ({}, {} per type, seed {}, codes {}, {}^3 grid{}): `diagnose` = the requested type\n\n\
         | type | subjects | consistent | rate |\n|---|---|---|---|\n",
        a.model.display(),
        m.config.preset,
        a.n,
        a.seed,
        code.describe(),
        a.size,
        if a.largest_component { ", largest component per structure" } else { "" }
    );
    for d in &types {
        let mut ok = 0;
        for i in 0..a.n {
            let mut map = implicit::sample_label_map(&m, d, &code, a.seed, i, a.size)?;
            if a.largest_component {
                topology::keep_largest_components(&mut map);
            }
            let diagnosed = implicit::diagnose(&map);
            let consistent = diagnosed == d.to_string();
            ok += consistent as usize;
            csv.push_str(&format!("{d},{i},{diagnosed},{consistent}\n"));
            if a.write_maps {
                let dir = a.out.join(d.to_string().replace('+', "_"));
                std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
                nifti::write_label_map(
                    &dir.join(format!("{i:04}.nii.gz")),
                    &map,
                    LabelConvention::ImageChd,
                )?;
            }
            eprintln!(
                "sample: {d} {i}: diagnosed {diagnosed} ({:.0} s)",
                clock.elapsed().as_secs_f64()
            );
        }
        md.push_str(&format!(
            "| {d} | {} | {ok} | {:.0} % |\n",
            a.n,
            100.0 * ok as f64 / a.n.max(1) as f64
        ));
    }
    crate::fsutil::write_atomic(&a.out.join("samples.csv"), csv.as_bytes())?;
    crate::fsutil::write_atomic(&a.out.join("samples.md"), md.as_bytes())?;
    print!("{md}");
    println!(
        "wrote {}/samples.csv, samples.md in {:.0} s",
        a.out.display(),
        clock.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
