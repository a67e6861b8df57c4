//! Command-line interface: the command table, dispatch, and the output
//! helpers every command uses. Each command's arguments and runner are in
//! `commands/<command>.rs`, a thin layer over the library; arguments that
//! several commands share are in `args.rs`. Errors carry the file and the cause.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::io::Write;
use std::process::ExitCode;
use std::time::Instant;

/// Standard output that a closed pipe cannot break (`chdmesh diagnose F
/// --json | head -1`): after the first EPIPE, output is dropped while the
/// work goes on to its end (a run is never left half-written), and the
/// program then exits as a pipe-closed command does: status 141, no
/// message.
static STDOUT_CLOSED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub(crate) fn write_stdout(args: std::fmt::Arguments) {
    use std::sync::atomic::Ordering::Relaxed;
    if STDOUT_CLOSED.load(Relaxed) {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            STDOUT_CLOSED.store(true, Relaxed);
        }
    }
}

/// `print!` through [`write_stdout`].
macro_rules! out {
    ($($arg:tt)*) => { $crate::cli::write_stdout(format_args!($($arg)*)) };
}

/// `println!` through [`write_stdout`].
macro_rules! outln {
    () => { $crate::cli::write_stdout(format_args!("\n")) };
    ($($arg:tt)*) => { $crate::cli::write_stdout(format_args!("{}\n", format_args!($($arg)*))) };
}

/// Status of a process whose stdout pipe was closed (128 + SIGPIPE).
const PIPE_CLOSED_STATUS: u8 = 141;

mod args;
mod commands;

pub use args::{in_flags, with_flags, LabelsArg};
use commands::{
    cohort, diagnose, eval, generate, labelmap, mesh, phantom, preview, sample, synth, train,
    validate,
};

#[derive(Parser)]
#[command(
    name = "chdmesh",
    version,
    about = "Simulation-ready whole-heart meshes with congenital heart defects (SDF4CHD)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate the synthetic CHD phantom cohort (label maps, diagnosis.csv, subjects.json).
    Phantom(phantom::PhantomArgs),
    /// Topology checker: contacts between structures, components, and the diagnosis they imply.
    Diagnose(diagnose::DiagnoseArgs),
    /// Draw three orthogonal slices of a label map, coloured by structure, with a legend.
    Preview(preview::PreviewArgs),
    /// Print a label map's grid, affine and per-structure voxel counts.
    Info(labelmap::InfoArgs),
    /// Rewrite a label map in another label convention.
    Relabel(labelmap::RelabelArgs),
    /// Resample a label map to an isotropic grid (nearest neighbour).
    Resample(labelmap::ResampleArgs),
    /// Validation gate for surfaces and volumes: self-intersections within and between
    /// structures, manifoldness, TetGen quality. Exits 2 when a gate fails.
    Validate(validate::ValidateArgs),
    /// Surfaces and volume meshes of every structure of a segmentation (extract, remesh,
    /// validate, tetrahedralise, write .vtp/.vtu).
    Mesh(mesh::MeshArgs),
    /// Train the SDF4CHD model on a cohort folder (labels/*.nii.gz + diagnosis.csv).
    Train(train::TrainArgs),
    /// Write the type template of a trained model for a CHD type as a label map.
    TypeTemplate(train::TypeTemplateArgs),
    /// Template stage: mesh a type's template (cached per model, type and options).
    Template(generate::TemplateCmdArgs),
    /// Generate vertex-corresponding meshes of a CHD type: template -> flow -> validation -> files.
    /// Exits 2 when a subject fails a gate.
    Generate(generate::GenerateArgs),
    /// Interpolate between two types (fixed shape code) or two shape codes (fixed type).
    Interpolate(generate::InterpolateArgs),
    /// Cohort sweep from a config: subjects in parallel, resumable, --shard I/N, gates, manifest,
    /// contact sheet. `chdmesh cohort merge SWEEP.toml` joins shards. Exits 2 when a subject fails.
    Cohort(cohort::CohortArgs),
    /// MAP-fit the shape and correction codes of a label map (network frozen).
    Fit(generate::FitArgs),
    /// Dice per structure and whole heart, seen (training codes) and unseen (fitted) subjects.
    Eval(eval::EvalArgs),
    /// Evaluate several models (SDF4CHD, baselines) on the same split; one Dice and
    /// diagnosis-consistency table (compare.md, compare.json).
    Compare(eval::CompareArgs),
    /// A synthetic CT-like image of a label map (same grid and affine): contrast-enhanced
    /// cardiac CT in HU, or domain-randomised contrasts.
    SynthImage(synth::SynthImageArgs),
    /// Image-segmentation pairs of phantom cohorts and generated runs as an nnU-Net v2
    /// raw dataset (imagesTr, labelsTr, dataset.json).
    NnunetExport(synth::NnunetExportArgs),
    /// Decode label maps straight from sampled shape codes (any architecture, no meshes)
    /// and report how many `diagnose` as the requested type.
    Sample(sample::SampleArgs),
}

/// Parses the command line and runs the command. A usage error is an
/// error like any other (exit status 1; 2 is kept for a failed gate).
pub fn run() -> Result<ExitCode> {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return Ok(ExitCode::SUCCESS);
        }
        Err(e) => {
            let _ = e.print();
            return Ok(ExitCode::from(1));
        }
    };
    let status = dispatch(cli.command)?;
    if STDOUT_CLOSED.load(std::sync::atomic::Ordering::Relaxed) {
        return Ok(ExitCode::from(PIPE_CLOSED_STATUS));
    }
    Ok(status)
}

fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Phantom(a) => phantom::run_phantom(a),
        Command::Diagnose(a) => diagnose::run_diagnose(a),
        Command::Preview(a) => preview::run_preview(a),
        Command::Info(a) => labelmap::run_info(a),
        Command::Relabel(a) => labelmap::run_relabel(a),
        Command::Resample(a) => labelmap::run_resample(a),
        Command::Validate(a) => validate::run_validate(a),
        Command::Mesh(a) => mesh::run_mesh(a),
        Command::Train(a) => train::run_train(a),
        Command::TypeTemplate(a) => train::run_type_template(a),
        Command::Template(a) => generate::run_template(a),
        Command::Generate(a) => generate::run_generate(a),
        Command::Interpolate(a) => generate::run_interpolate(a),
        Command::Cohort(a) => cohort::run_cohort(a),
        Command::Fit(a) => generate::run_fit(a),
        Command::Eval(a) => eval::run_eval(a),
        Command::Compare(a) => eval::run_compare(a),
        Command::Sample(a) => sample::run_sample(a),
        Command::SynthImage(a) => synth::run_synth_image(a),
        Command::NnunetExport(a) => synth::run_nnunet_export(a),
    }
}

/// Progress with an ETA on stderr: one rewritten line on a terminal, a line
/// per tenth of the work otherwise (logs stay readable).
pub fn progress_printer(what: &'static str) -> impl Fn(usize, usize) + Sync {
    use std::io::IsTerminal;
    let start = Instant::now();
    let tty = std::io::stderr().is_terminal();
    move |done: usize, total: usize| {
        let step = (total / 10).max(1);
        if !tty && !done.is_multiple_of(step) && done != total {
            return;
        }
        let el = start.elapsed().as_secs_f64();
        let eta = if done > 0 {
            el / done as f64 * (total - done) as f64
        } else {
            0.0
        };
        let line = format!("{what}: {done}/{total}  {el:.0} s elapsed, ETA {eta:.0} s");
        let mut e = std::io::stderr().lock();
        let _ = if tty {
            write!(e, "\r{line}   ")
        } else {
            writeln!(e, "{line}")
        };
        if tty && done == total {
            let _ = writeln!(e);
        }
    }
}
