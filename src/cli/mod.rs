//! Command-line interface: argument parsing and dispatch. Each subcommand is
//! a thin layer over a library module; errors carry the file and the cause.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::anatomy::{Diagnosis, LabelConvention};
use crate::dataset::{self, CohortDir};
use crate::labelmap::{nifti, resample, LabelMap};
use crate::model::settings;
use crate::phantom::{self, CohortOptions};
use crate::{meshing, meshio, preview, topology, validate};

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

mod cohort;
mod eval;
mod generate;
mod sample;
mod synth;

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
    Phantom(PhantomArgs),
    /// Topology checker: contacts between structures, components, and the diagnosis they imply.
    Diagnose(DiagnoseArgs),
    /// Draw three orthogonal slices of a label map, coloured by structure, with a legend.
    Preview(PreviewArgs),
    /// Print a label map's grid, affine and per-structure voxel counts.
    Info(InfoArgs),
    /// Rewrite a label map in another label convention.
    Relabel(RelabelArgs),
    /// Resample a label map to an isotropic grid (nearest neighbour).
    Resample(ResampleArgs),
    /// Validation gate for surfaces and volumes: self-intersections within and between
    /// structures, manifoldness, TetGen quality. Exits 2 when a gate fails.
    Validate(ValidateArgs),
    /// Surfaces and volume meshes of every structure of a segmentation (extract, remesh,
    /// validate, tetrahedralise, write .vtp/.vtu).
    Mesh(MeshArgs),
    /// Train the SDF4CHD model on a cohort folder (labels/*.nii.gz + diagnosis.csv).
    Train(TrainArgs),
    /// Write the type template of a trained model for a CHD type as a label map.
    TypeTemplate(TypeTemplateArgs),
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

#[derive(Args, Clone)]
pub struct LabelsArg {
    /// Label convention of the input file: imagechd (1 LV 2 RV 3 LA 4 RA 5 Myo 6 Ao 7 PA),
    /// mmwhs (1 Myo 2 LA 3 LV 4 RA 5 RV 6 Ao 7 PA) or mmwhs-raw (205/420/500/550/600/820/850).
    #[arg(long, default_value = "imagechd")]
    pub labels: LabelConvention,
}

impl LabelsArg {
    fn read(&self, path: &Path) -> Result<LabelMap> {
        Ok(nifti::read_label_map(path, self.labels)?)
    }
}

#[derive(Args)]
struct PhantomArgs {
    /// Output folder (created).
    #[arg(long, short)]
    out: PathBuf,
    /// Number of subjects; the ImageCHD mix of 14 types is kept (111 = the full composition).
    #[arg(long, default_value_t = 111)]
    n: usize,
    /// Generate these CHD types instead of the ImageCHD mix, in equal shares
    /// (repeatable: --type Normal --type VSD+ToF).
    #[arg(long = "type", value_name = "TYPE")]
    types: Vec<Diagnosis>,
    /// Cohort seed: the same seed gives byte-identical files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Grid size (voxels per axis).
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Isotropic voxel spacing in mm.
    #[arg(long, default_value_t = 1.25)]
    spacing: f64,
    /// Also write a synthetic image of every subject (images/<subject>.nii.gz, default
    /// appearance options, seeded by --seed and the subject's name): ct or random.
    #[arg(long, value_name = "MODE")]
    image: Option<crate::synth::ImageMode>,
    /// real: a real CT heart under smooth random deformations, defects cut into its
    /// geometry; ellipsoid: ellipsoids and tubes.
    #[arg(long, value_enum, default_value_t = phantom::PhantomStyle::default())]
    style: phantom::PhantomStyle,
    /// The real style's base anatomy: a normal whole-heart label map (default: the
    /// shipped real CT heart, templates/anatomy/wh-1.25mm.nii.gz).
    #[arg(long, value_name = "MAP")]
    base: Option<PathBuf>,
    /// Label convention of --base.
    #[arg(long, default_value = "imagechd")]
    base_labels: LabelConvention,
    /// Where the real style cuts a VSD.
    #[arg(long, value_enum, default_value_t = phantom::real::VsdSite::default())]
    vsd_site: phantom::real::VsdSite,
    /// Strength of the real style's random deformations (1: the training cohort's
    /// range; 2 or more: strong deformations, for judging how a model generalises).
    #[arg(long, default_value_t = 1.0)]
    deformation: f64,
}

#[derive(Args)]
struct DiagnoseArgs {
    /// Label map (.nii / .nii.gz); omit with --cohort.
    file: Option<PathBuf>,
    #[command(flatten)]
    labels: LabelsArg,
    /// Print the full report as JSON.
    #[arg(long)]
    json: bool,
    /// Smallest contact area (mm^2) that counts as a connection.
    #[arg(long, default_value_t = topology::DEFAULT_MIN_CONTACT_MM2)]
    min_contact_mm2: f64,
    /// Exit non-zero unless the diagnosis equals this type (e.g. VSD+PuA).
    #[arg(long)]
    expect: Option<Diagnosis>,
    /// Diagnose a whole phantom cohort folder against its diagnosis.csv;
    /// writes diagnose_report.csv and diagnose_report.json into it.
    #[arg(long, conflicts_with = "file")]
    cohort: Option<PathBuf>,
}

#[derive(Args)]
struct PreviewArgs {
    file: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    /// Output PNG.
    #[arg(long, short)]
    output: PathBuf,
    /// Title line (default: the file name and its diagnosis).
    #[arg(long)]
    title: Option<String>,
    /// An image on the label map's grid (e.g. from synth-image), drawn as a grey
    /// underlay with the structures as outlines.
    #[arg(long)]
    image: Option<PathBuf>,
    /// Grey window of the underlay, LEVEL,WIDTH (default: 150,900 for HU images,
    /// else the 1st to 99th percentile).
    #[arg(long, value_name = "LEVEL,WIDTH", allow_hyphen_values = true)]
    window: Option<String>,
}

#[derive(Args)]
struct InfoArgs {
    file: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct RelabelArgs {
    input: PathBuf,
    output: PathBuf,
    #[arg(long)]
    from: LabelConvention,
    #[arg(long)]
    to: LabelConvention,
}

#[derive(Args)]
struct ValidateArgs {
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

#[derive(Args)]
struct MeshArgs {
    /// Label map (.nii / .nii.gz).
    file: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    /// Output folder.
    #[arg(long, short)]
    out: PathBuf,
    /// Target edge length of the surfaces (mm).
    #[arg(long, default_value_t = 1.5)]
    target_edge: f64,
    /// Gaussian smoothing of each structure's mask before extraction (mm; the paper
    /// uses 2; off by default: it erodes thin vessels).
    #[arg(long, default_value_t = 0.0)]
    smooth_mm: f64,
    /// Taubin (non-shrinking) smoothing passes on each extracted surface.
    #[arg(long, default_value_t = 0)]
    taubin: usize,
    /// How the volume is built: conforming (one multi-domain mesh, CGAL Mesh_3: structures
    /// share their interfaces) or per-structure (each structure remeshed and tetrahedralised
    /// on its own by TetGen; surfaces may cross between structures) [default: conforming,
    /// per-structure with --no-volume].
    #[arg(long)]
    volume: Option<crate::conforming::VolumeKind>,
    /// Surfaces only (per-structure surfaces, no volume meshes).
    #[arg(long)]
    no_volume: bool,
    /// Also write one binary STL per structure.
    #[arg(long)]
    stl: bool,
    /// Also write the svMultiPhysics mesh-complete layout per structure.
    #[arg(long)]
    svmp: bool,
    /// Also write `mesh.msh` (Gmsh 4.1, physical groups by structure and
    /// patch; conforming volumes).
    #[arg(long)]
    gmsh: bool,
    /// Also write rule-based fibres on the myocardium (`fibres.vtu`, and
    /// `FIB_DIR` files under `svmp/solid/` with --svmp; conforming volumes).
    #[arg(long)]
    fibres: bool,
    /// Also write openCARP files (`opencarp/`: .pts in um, .elem, .lon,
    /// .surf per patch, apex.vtx; computes the fibres; conforming volumes).
    #[arg(long)]
    opencarp: bool,
    /// Write into --out even if it holds files an earlier `mesh` did not write
    /// (they may be overwritten).
    #[arg(long)]
    force: bool,
}

#[derive(Args)]
struct TrainArgs {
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

#[derive(Args)]
struct TypeTemplateArgs {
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

#[derive(Args)]
struct ResampleArgs {
    input: PathBuf,
    output: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    /// Isotropic output spacing (mm).
    #[arg(long)]
    spacing: f64,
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
        Command::Phantom(a) => run_phantom(a),
        Command::Diagnose(a) => run_diagnose(a),
        Command::Preview(a) => run_preview(a),
        Command::Info(a) => run_info(a),
        Command::Relabel(a) => run_relabel(a),
        Command::Resample(a) => run_resample(a),
        Command::Validate(a) => run_validate(a),
        Command::Mesh(a) => run_mesh(a),
        Command::Train(a) => run_train(a),
        Command::TypeTemplate(a) => run_type_template(a),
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

fn run_phantom(a: PhantomArgs) -> Result<ExitCode> {
    if a.size < 16 || a.spacing.is_nan() || a.spacing <= 0.0 {
        bail!(
            "--size must be at least 16 and --spacing positive (got {} and {})",
            a.size,
            a.spacing
        );
    }
    crate::labelmap::check_grid([a.size; 3], "the phantom grid", "--size")?;
    if a.base.is_some() && a.style != phantom::PhantomStyle::Real {
        bail!("--base is a base anatomy for --style real");
    }
    let opts = CohortOptions {
        style: a.style,
        base: a.base.map_or(phantom::real::BaseChoice::Shipped, |p| {
            phantom::real::BaseChoice::File(p, a.base_labels)
        }),
        shape: phantom::real::ShapeOptions {
            vsd_site: a.vsd_site,
            deformation: a.deformation,
        },
        n: a.n,
        types: a.types,
        seed: a.seed,
        size: a.size,
        spacing_mm: a.spacing,
        image: a.image.map(|mode| crate::synth::SynthOptions {
            mode,
            seed: a.seed,
            ..crate::synth::SynthOptions::default()
        }),
    };
    let t = Instant::now();
    let written = phantom::write_cohort(&a.out, &opts, &progress_printer("phantom"))?;
    let plans = &written.plans;
    let secs = t.elapsed().as_secs_f64();
    outln!(
        "wrote {} phantoms ({}^3 at {} mm) to {} in {:.1} s ({:.2} subjects/s): labels/*.nii.gz, diagnosis.csv, subjects.json",
        plans.len(),
        a.size,
        a.spacing,
        a.out.display(),
        secs,
        plans.len() as f64 / secs
    );
    if let Some(line) = written.redraw_summary() {
        outln!("{line}; each subject's reasons are in subjects.json");
    }
    Ok(ExitCode::SUCCESS)
}

fn run_diagnose(a: DiagnoseArgs) -> Result<ExitCode> {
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
    let report = topology::analyse(&map, a.min_contact_mm2);
    if a.json {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            file: String,
            labels: String,
            #[serde(flatten)]
            report: &'a topology::TopologyReport,
        }
        let out = Out {
            file: file.display().to_string(),
            labels: a.labels.labels.to_string(),
            report: &report,
        };
        outln!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        outln!("{}", file.display());
        out!("{}", topology::summary(&report));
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
    let rows = dataset::diagnose_cohort(&folder, min_contact_mm2, &progress_printer("diagnose"))?;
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
        folder.root().join(dataset::DIAGNOSE_REPORT_CSV).display()
    );
    Ok(if mismatches == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn run_preview(a: PreviewArgs) -> Result<ExitCode> {
    let png = a
        .output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !png {
        bail!(
            "{}: previews are PNG files; name the output *.png",
            a.output.display()
        );
    }
    let map = a.labels.read(&a.file)?;
    let title = match a.title {
        Some(t) => t,
        None => {
            let d = topology::read_heart(&map);
            let name = a
                .file
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned());
            format!("{name}  diagnosis: {d}")
        }
    };
    match &a.image {
        Some(path) => {
            let underlay = read_underlay(path, &map, a.window.as_deref())?;
            preview::write_preview_with_underlay(&a.output, &map, &underlay, &title)?;
        }
        None => preview::write_preview(&a.output, &map, &title)?,
    }
    outln!("wrote {}", a.output.display());
    Ok(ExitCode::SUCCESS)
}

/// `mesh` writes into a folder only when it is empty, new, or an earlier
/// `mesh` output (its `report.json` lists every file in it).
fn refuse_foreign_mesh_files(out: &Path) -> Result<()> {
    let listed: Vec<PathBuf> = std::fs::read(out.join("report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["files"].as_array().cloned())
        .map_or_else(Vec::new, |f| {
            f.iter()
                .filter_map(|x| x.as_str().map(PathBuf::from))
                .collect()
        });
    let known =
        |rel: &Path| rel == Path::new("report.json") || listed.iter().any(|f| f.ends_with(rel));
    crate::fsutil::refuse_unknown_files(out, &known, "chdmesh mesh")
        .map_err(|e| anyhow::anyhow!("{e} (or pass --force)"))
}

/// The image at `path` as a grey underlay of `map`: the same grid and
/// affine (to f32 precision, as both come from NIfTI headers) are required.
fn read_underlay(path: &Path, map: &LabelMap, window: Option<&str>) -> Result<preview::Underlay> {
    let (hdr, values) = nifti::read_values(path)?;
    let affine = hdr.affine_mm();
    let close = (0..3).all(|r| {
        (0..4).all(|c| {
            (affine[(r, c)] - map.affine[(r, c)]).abs() <= 1e-4 * (1.0 + map.affine[(r, c)].abs())
        })
    });
    if hdr.dims != map.dims || !close {
        bail!(
            "{}: the image's grid {:?} and affine differ from the label map's {:?}: an underlay must share the map's grid",
            path.display(),
            hdr.dims,
            map.dims
        );
    }
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    let (lo, hi) = match window {
        Some(w) => parse_window(w)?,
        None => preview::default_window(&values),
    };
    Ok(preview::Underlay { values, lo, hi })
}

/// `LEVEL,WIDTH` -> the grey range.
fn parse_window(w: &str) -> Result<(f32, f32)> {
    let parts: Vec<f64> = w
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--window must be LEVEL,WIDTH (got '{w}')"))?;
    match parts[..] {
        [l, wd] if l.is_finite() && wd.is_finite() && wd > 0.0 => {
            Ok(((l - wd / 2.0) as f32, (l + wd / 2.0) as f32))
        }
        _ => bail!("--window must be LEVEL,WIDTH with a positive width (got '{w}')"),
    }
}

fn run_info(a: InfoArgs) -> Result<ExitCode> {
    let map = a.labels.read(&a.file)?;
    let counts = map.label_counts();
    let mut count_map = serde_json::Map::new();
    count_map.insert("background".into(), counts[0].into());
    for s in crate::anatomy::Structure::ALL {
        count_map.insert(s.name().into(), counts[s.label() as usize].into());
    }
    let affine: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| map.affine[(r, c)]).collect())
        .collect();
    let v = serde_json::json!({
        "file": a.file.display().to_string(),
        "labels": a.labels.labels.to_string(),
        "dims": map.dims,
        "spacing": map.spacing(),
        "affine": affine,
        "counts": count_map,
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!("{}", a.file.display());
        outln!("  dims {:?}, spacing {:.4?} mm", map.dims, map.spacing());
        for r in &affine {
            outln!(
                "  [{:>10.4} {:>10.4} {:>10.4} {:>10.4}]",
                r[0],
                r[1],
                r[2],
                r[3]
            );
        }
        for (k, n) in count_map {
            outln!("  {k:<10} {n}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_relabel(a: RelabelArgs) -> Result<ExitCode> {
    let map = nifti::read_label_map(&a.input, a.from)?;
    nifti::write_label_map(&a.output, &map, a.to)?;
    outln!("wrote {} ({} -> {})", a.output.display(), a.from, a.to);
    Ok(ExitCode::SUCCESS)
}

fn run_resample(a: ResampleArgs) -> Result<ExitCode> {
    if a.spacing.is_nan() || a.spacing <= 0.0 {
        bail!("--spacing must be positive (got {})", a.spacing);
    }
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

/// A file's surface: a surface file as it is, a volume's boundary per region.
fn read_for_validation(path: &Path, conv: LabelConvention) -> Result<crate::mesh::TriMesh> {
    let is_vtu = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("vtu"));
    if is_vtu {
        if let Ok(v) = meshio::read_volume(path) {
            return Ok(validate::boundary_surface(&v));
        }
    }
    Ok(meshio::read_surface(path, conv)?)
}

fn run_validate(a: ValidateArgs) -> Result<ExitCode> {
    let opts = validate_options(&a)?;
    let mut reports = Vec::new();
    for f in &a.files {
        let mesh = read_for_validation(f, a.labels.labels)?;
        if mesh.triangles.is_empty() {
            bail!("{}: the file holds no triangles", f.display());
        }
        let r = validate::validate_surface(&f.display().to_string(), &mesh, &opts)?;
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

fn run_mesh(a: MeshArgs) -> Result<ExitCode> {
    meshing::check_mesh_options(a.target_edge, a.smooth_mm, a.taubin)?;
    let started = Instant::now();
    let map = a.labels.read(&a.file)?;
    use crate::conforming::VolumeKind;
    let kind = a.volume.unwrap_or(if a.no_volume {
        VolumeKind::PerStructure
    } else {
        VolumeKind::Conforming
    });
    let engine = match (kind, a.no_volume) {
        (VolumeKind::Conforming, true) => {
            bail!("--no-volume needs --volume per-structure (the conforming mesher meshes volumes)")
        }
        (VolumeKind::Conforming, false) => {
            meshing::VolumeEngine::Conforming(crate::conforming::ConformingOptions {
                edge_mm: a.target_edge,
                ..Default::default()
            })
        }
        (VolumeKind::PerStructure, _) => {
            meshing::VolumeEngine::PerStructure(meshing::MeshingOptions {
                smooth_mm: a.smooth_mm,
                taubin_iterations: a.taubin,
                target_edge_mm: a.target_edge,
                tetrahedralize: !a.no_volume,
                ..meshing::MeshingOptions::default()
            })
        }
    };
    let request = meshing::SegmentationMeshing {
        input: &a.file,
        labels: a.labels.labels,
        engine,
        outputs: meshing::OutputOptions {
            stl: a.stl,
            svmp: a.svmp,
            gmsh: a.gmsh,
            opencarp: a.opencarp,
            fibres: a.fibres,
        },
        started,
    };
    if !a.force {
        refuse_foreign_mesh_files(&a.out)?;
    }
    let (report, files) = meshing::mesh_segmentation(&map, &request, &a.out)
        .with_context(|| format!("meshing {}", a.file.display()))?;
    out!("{}", validate::table(&report));
    outln!(
        "wrote {files} files to {} in {:.1} s (report.json)",
        a.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(if report.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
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

fn run_train(a: TrainArgs) -> Result<ExitCode> {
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

fn run_type_template(a: TypeTemplateArgs) -> Result<ExitCode> {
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
        crate::topology::keep_largest_components(&mut map);
    }
    nifti::write_label_map(&a.output, &map, LabelConvention::ImageChd)?;
    outln!(
        "wrote {} ({}^3, type template of {diagnosis})",
        a.output.display(),
        a.size
    );
    if let Some(png) = &a.preview {
        preview::write_preview(png, &map, &format!("type template: {diagnosis}"))?;
        outln!("wrote {}", png.display());
    }
    Ok(ExitCode::SUCCESS)
}
