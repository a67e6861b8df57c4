//! `chdmesh diagnose`: the topology checker on one label map or a cohort folder.

use crate::base::anatomy::Diagnosis;
use crate::cli::{progress_printer, LabelsArg};
use crate::diagnose;
use crate::labelmap::dataset::CohortDir;
use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
pub(crate) struct DiagnoseArgs {
    /// Label map (.nii / .nii.gz); omit with --cohort.
    file: Option<PathBuf>,
    #[command(flatten)]
    labels: LabelsArg,
    /// Print the full report as JSON.
    #[arg(long)]
    json: bool,
    /// Smallest contact area (mm^2) that counts as a connection.
    #[arg(long, default_value_t = diagnose::DEFAULT_MIN_CONTACT_MM2)]
    min_contact_mm2: f64,
    /// Exit non-zero unless the diagnosis equals this type (e.g. VSD+PuA).
    #[arg(long)]
    expect: Option<Diagnosis>,
    /// Diagnose a whole phantom cohort folder against its diagnosis.csv;
    /// writes diagnose_report.csv and diagnose_report.json into it.
    #[arg(long, conflicts_with = "file")]
    cohort: Option<PathBuf>,
}

pub(crate) fn run_diagnose(a: DiagnoseArgs) -> Result<ExitCode> {
    if !(a.min_contact_mm2.is_finite() && a.min_contact_mm2 > 0.0) {
        bail!(
            "--min-contact-mm2 must be a positive area (got {})",
            a.min_contact_mm2
        );
    }
    if let Some(dir) = &a.cohort {
        return diagnose_cohort(dir, a.min_contact_mm2);
    }
    let Some(file) = &a.file else {
        bail!("diagnose needs a label map (or --cohort DIR)")
    };
    let map = a.labels.read(file)?;
    let report = diagnose::analyse(&map, a.min_contact_mm2);
    if a.json {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            file: String,
            labels: String,
            #[serde(flatten)]
            report: &'a diagnose::TopologyReport,
        }
        let out = Out {
            file: file.display().to_string(),
            labels: a.labels.labels.to_string(),
            report: &report,
        };
        outln!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        outln!("{}", file.display());
        out!("{}", diagnose::summary(&report));
    }
    if let Some(e) = a.expect {
        if !report.is(&e) {
            eprintln!(
                "chdmesh: {}: diagnosis {} differs from the expected {}",
                file.display(),
                report.diagnosis_text(),
                e
            );
            return Ok(ExitCode::from(2));
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn diagnose_cohort(dir: &Path, min_contact_mm2: f64) -> Result<ExitCode> {
    let folder = CohortDir::new(dir);
    let rows = crate::diagnose::cohort::diagnose_cohort(
        &folder,
        min_contact_mm2,
        &progress_printer("diagnose"),
    )?;
    outln!("{:<14} {:>5} {:>8}", "type", "n", "correct");
    let mut types: Vec<String> = rows.iter().map(|r| r.truth.to_string()).collect();
    types.sort();
    types.dedup();
    for t in types {
        let of: Vec<_> = rows.iter().filter(|r| r.truth.to_string() == t).collect();
        let good = of.iter().filter(|r| r.matches()).count();
        outln!("{:<14} {:>5} {:>8}", t, of.len(), good);
    }
    let mismatches = rows.iter().filter(|r| !r.matches()).count();
    outln!(
        "{} of {} subjects diagnosed as their ground truth; report: {}",
        rows.len() - mismatches,
        rows.len(),
        folder
            .root()
            .join(crate::diagnose::cohort::DIAGNOSE_REPORT_CSV)
            .display()
    );
    Ok(if mismatches == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
