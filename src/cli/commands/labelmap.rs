//! `chdmesh info`, `relabel` and `resample`: label-map utilities.

use crate::base::anatomy::LabelConvention;
use crate::base::fsutil::refuse_input_as_output;
use crate::cli::LabelsArg;
use crate::labelmap::{nifti, resample};
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub(crate) struct InfoArgs {
    file: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(crate) struct RelabelArgs {
    input: PathBuf,
    output: PathBuf,
    #[arg(long)]
    from: LabelConvention,
    #[arg(long)]
    to: LabelConvention,
}

#[derive(Args)]
pub(crate) struct ResampleArgs {
    input: PathBuf,
    output: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    /// Isotropic output spacing (mm).
    #[arg(long)]
    spacing: f64,
}

/// `chdmesh info --json` (fields in name order, as the report has had them).
#[derive(serde::Serialize)]
struct InfoReport {
    affine: Vec<Vec<f64>>,
    /// Voxels per label name (`background` too).
    counts: std::collections::BTreeMap<String, usize>,
    dims: [usize; 3],
    file: String,
    labels: String,
    spacing: [f64; 3],
}

pub(crate) fn run_info(a: InfoArgs) -> Result<ExitCode> {
    let map = a.labels.read(&a.file)?;
    let counts = map.label_counts();
    let mut count_map = std::collections::BTreeMap::new();
    count_map.insert("background".to_string(), counts[0]);
    for s in crate::base::anatomy::Structure::ALL {
        count_map.insert(s.name().to_string(), counts[s.label() as usize]);
    }
    let affine: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| map.affine[(r, c)]).collect())
        .collect();
    let v = InfoReport {
        affine,
        counts: count_map,
        dims: map.dims,
        file: a.file.display().to_string(),
        labels: a.labels.labels.to_string(),
        spacing: map.spacing(),
    };
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!("{}", a.file.display());
        outln!("  dims {:?}, spacing {:.4?} mm", map.dims, map.spacing());
        for r in &v.affine {
            outln!(
                "  [{:>10.4} {:>10.4} {:>10.4} {:>10.4}]",
                r[0],
                r[1],
                r[2],
                r[3]
            );
        }
        for (k, n) in &v.counts {
            outln!("  {k:<10} {n}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn run_relabel(a: RelabelArgs) -> Result<ExitCode> {
    refuse_input_as_output(&[&a.input], &a.output)?;
    let map = nifti::read_label_map(&a.input, a.from)?;
    nifti::write_label_map(&a.output, &map, a.to)?;
    outln!("wrote {} ({} -> {})", a.output.display(), a.from, a.to);
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn run_resample(a: ResampleArgs) -> Result<ExitCode> {
    if a.spacing.is_nan() || a.spacing <= 0.0 {
        bail!("--spacing must be positive (got {})", a.spacing);
    }
    refuse_input_as_output(&[&a.input], &a.output)?;
    let map = a.labels.read(&a.input)?;
    let (dims, _) = resample::isotropic_grid(&map, a.spacing);
    crate::labelmap::check_grid(
        dims,
        &format!("resampling to {} mm", a.spacing),
        "--spacing",
    )?;
    let out = resample::resample_isotropic(&map, a.spacing);
    nifti::write_label_map(&a.output, &out, a.labels.labels)?;
    outln!(
        "wrote {} ({:?} at {} mm)",
        a.output.display(),
        out.dims,
        a.spacing
    );
    Ok(ExitCode::SUCCESS)
}
