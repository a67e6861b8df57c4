//! `chdmesh validate`: the validation gates on surface and volume files.

use crate::cli::LabelsArg;
use crate::volume::validate;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub(crate) struct ValidateArgs {
    /// Surfaces (.vtp, .stl) or volumes (.vtu, their boundary is checked).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Label convention of the files' region ids (wh_template.vtp: mmwhs).
    #[command(flatten)]
    labels: LabelsArg,
    /// Library that finds the intersecting face pairs.
    #[arg(long, default_value = "cgal")]
    engine: validate::Engine,
    /// Tetrahedralise each structure with TetGen (-pq1.414Y) and report tet quality.
    #[arg(long)]
    tetrahedralize: bool,
    /// Gate: most intersecting face pairs between any two structures.
    #[arg(long)]
    max_intersections_between: Option<usize>,
    /// Gate: most intersecting face pairs within any structure.
    #[arg(long, default_value_t = 0)]
    max_intersections_within: usize,
    /// Gate: smallest scaled Jacobian (implies --tetrahedralize).
    #[arg(long)]
    min_scaled_jacobian: Option<f64>,
    /// Print the reports as JSON.
    #[arg(long)]
    json: bool,
}

fn validate_options(a: &ValidateArgs) -> Result<validate::ValidateOptions> {
    Ok(validate::ValidateOptions {
        engine: a.engine,
        max_within: a.max_intersections_within,
        max_between: a.max_intersections_between,
        tetrahedralize: a.tetrahedralize,
        min_scaled_jacobian: a.min_scaled_jacobian,
        ..validate::ValidateOptions::default()
    })
}

pub(crate) fn run_validate(a: ValidateArgs) -> Result<ExitCode> {
    let opts = validate_options(&a)?;
    let mut reports = Vec::new();
    for f in &a.files {
        let r = validate::validate_file(f, a.labels.labels, &opts)?;
        if !a.json {
            out!("{}", validate::table(&r));
        }
        reports.push(r);
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(if reports.iter().all(|r| r.passed) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
