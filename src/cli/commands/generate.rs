//! `chdmesh template`, `generate` and `interpolate`: thin layers over
//! [`crate::generate`].

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::base::anatomy::Diagnosis;
use crate::cli::in_flags;
use crate::cohort::{manifest, sheet, ManifestRow};
use crate::export::per_structure::write_outputs;
use crate::generate::{
    self, flow, CodeSource, GenerateOptions, SubjectRecord, TemplateOptions, TypeTemplate,
};
use crate::mesh::io::OutputOptions;
use crate::model::checkpoint::{self, LoadedModel};
use crate::volume::conforming::caps::CapPlanes;
use crate::volume::per_structure::MeshingOptions;

/// Template-stage options shared by every command that meshes a type.
#[derive(Args, Clone)]
pub struct TemplateArgs {
    /// Model directory written by `chdmesh train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Voxels per axis of the fully evaluated coarse grid of the type template.
    #[arg(long, default_value_t = 32)]
    pub coarse: usize,
    /// Refinements by 2 near the level sets (32 with 2 gives 128^3).
    #[arg(long, default_value_t = 2)]
    pub levels: usize,
    /// Target edge length of the template surfaces (mm).
    #[arg(long, default_value_t = 2.0)]
    pub target_edge: f64,
    /// Template volume: conforming (one multi-domain mesh, CGAL Mesh_3) or per-structure
    /// (each structure remeshed and tetrahedralised by TetGen on its own).
    #[arg(long, default_value = "conforming")]
    pub volume: crate::volume::conforming::VolumeKind,
    /// Template cache folder (default: $XDG_CACHE_HOME/chdmesh/templates or ~/.cache/chdmesh/templates).
    #[arg(long)]
    pub cache: Option<PathBuf>,
}

impl TemplateArgs {
    fn options(&self) -> Result<TemplateOptions> {
        let o = TemplateOptions {
            coarse: self.coarse,
            levels: self.levels,
            meshing: MeshingOptions {
                target_edge_mm: self.target_edge,
                ..MeshingOptions::default()
            },
            conforming: self.volume.template_options(self.target_edge),
        };
        o.check().map_err(in_flags)?;
        Ok(o)
    }

    /// The options and the model, checked before any work: the template
    /// options, the exports against the template's volume, and the code
    /// source against the model.
    fn load_checked(&self, subject: &GenerateOptions) -> Result<LoadedModel> {
        self.options()?;
        crate::volume::check_exports(&subject.outputs, Some(self.volume)).map_err(in_flags)?;
        let m = self.load()?;
        subject.code.check(&m)?;
        Ok(m)
    }

    fn cache_root(&self) -> PathBuf {
        self.cache
            .clone()
            .unwrap_or_else(generate::template::default_cache_root)
    }

    fn load(&self) -> Result<LoadedModel> {
        Ok(checkpoint::load(&self.model)?)
    }

    fn template(&self, m: &LoadedModel, d: &Diagnosis) -> Result<TypeTemplate> {
        let t = Instant::now();
        let tt = generate::type_template(m, d, &self.options()?, &self.cache_root())
            .with_context(|| format!("template stage for {d} (model {})", self.model.display()))?;
        let verts: usize = tt.structures.iter().map(|s| s.surface.vertices.len()).sum();
        let tets: usize = match &tt.conforming {
            Some(c) => c.volume.tets.len(),
            None => tt
                .structures
                .iter()
                .map(|s| s.volume.as_ref().map_or(0, |v| v.tets.len()))
                .sum(),
        };
        eprintln!(
            "template {d}: {verts} surface vertices, {tets} tets ({}, {:.1} s)",
            if tt.from_cache { "cached" } else { "built" },
            t.elapsed().as_secs_f64()
        );
        Ok(tt)
    }
}

#[derive(Args)]
pub struct TemplateCmdArgs {
    #[command(flatten)]
    pub template: TemplateArgs,
    /// CHD type, e.g. Normal, VSD+ToF, or a 6-vector 0,1,0,0.5,0,0.
    #[arg(long = "type", value_name = "TYPE")]
    pub type_: Diagnosis,
    /// Write the template's meshes, label map and validation report here.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// How generated subjects get their codes and what is written.
#[derive(Args, Clone)]
pub struct SubjectArgs {
    /// Shape codes: training-stats (per-element mean and std of the training codes),
    /// training-span (the training codes' mean and covariance: their variation kept),
    /// prior (N(0, sigma^2)), subject:NAME (a training subject's code) or
    /// file:CODES.safetensors (written by `chdmesh fit`).
    #[arg(long, default_value = "training-stats")]
    pub code: CodeSource,
    /// Spread of sampled codes (training-stats, training-span: around the mean; prior: the std).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub sigma: f64,
    /// Voxel size of each subject's rasterised label map (mm).
    #[arg(long, default_value_t = 1.25)]
    pub raster_spacing: f64,
    #[command(flatten)]
    pub exports: crate::cli::args::ExportArgs,
    /// Fail subjects whose pushed volume has an inverted tet.
    #[arg(long)]
    pub reject_inverted: bool,
    /// Tetrahedralise each pushed surface with TetGen instead of pushing the template's tets
    /// (surfaces still correspond; volumes then do not).
    #[arg(long)]
    pub retetrahedralize: bool,
    /// Caps of a conforming volume: flat (every cap vertex moved onto its plane after the
    /// push, the untangling repairing what that folds) or as-pushed.
    #[arg(long, value_enum, default_value_t = CapPlanes::Flat, value_name = "HOW")]
    pub caps: CapPlanes,
    /// Also write a synthetic image of each subject's label map (image.nii.gz, its grid
    /// and affine; seeded by --seed and the subject's name): ct or random.
    #[arg(long, value_name = "MODE")]
    pub image: Option<crate::synth::ImageMode>,
    /// With --code file:: write the subject in the model's frame and at its scale, not
    /// on the fitted map's grid and in its frame (placement.json beside the codes).
    #[arg(long)]
    pub model_frame: bool,
}

impl SubjectArgs {
    pub fn options(&self, seed: u64) -> Result<GenerateOptions> {
        flow::check_sigma(self.sigma).map_err(|e| anyhow::anyhow!("--{e}"))?;
        generate::check_raster_spacing(self.raster_spacing, "--raster-spacing")?;
        let code = self.code.clone().with_sigma(self.sigma);
        if self.model_frame && !matches!(code, CodeSource::File(_)) {
            anyhow::bail!(
                "--model-frame applies to --code file: only (other codes have no patient frame)"
            );
        }
        let placement = code
            .placement(self.model_frame)
            .map_err(|e| anyhow::anyhow!("{e} (--model-frame)"))?;
        Ok(GenerateOptions {
            code,
            placement,
            seed,
            raster_spacing_mm: self.raster_spacing,
            outputs: self.exports.outputs(),
            reject_inverted: self.reject_inverted,
            retetrahedralize: self.retetrahedralize,
            cap_planes: self.caps,
            image: self.image,
            ..GenerateOptions::default()
        })
    }
}

#[derive(Args)]
pub struct GenerateArgs {
    #[command(flatten)]
    pub template: TemplateArgs,
    /// CHD type (repeatable: --type Normal --type VSD+ToF); N subjects of each.
    #[arg(long = "type", value_name = "TYPE", required = true)]
    pub types: Vec<Diagnosis>,
    /// Subjects per type.
    #[arg(long, default_value_t = 1)]
    pub n: usize,
    /// Code seed: subject i of a run with seed S always gets the same code.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// First code index (subjects are FIRST..FIRST+N).
    #[arg(long, default_value_t = 0)]
    pub first: usize,
    /// Output folder: one folder per subject, plus generate.json and manifest.csv.
    #[arg(long, short)]
    pub out: PathBuf,
    #[command(flatten)]
    pub subject: SubjectArgs,
}

#[derive(Args)]
pub struct InterpolateArgs {
    #[command(flatten)]
    pub template: TemplateArgs,
    /// Start type (type interpolation) or the fixed type (code interpolation).
    #[arg(long = "from-type", value_name = "TYPE")]
    pub from_type: Diagnosis,
    /// End type: interpolate the diagnosis vector with a fixed shape code.
    #[arg(long = "to-type", value_name = "TYPE")]
    pub to_type: Option<Diagnosis>,
    /// Code index of the start (and, for type interpolation, the fixed) shape code.
    #[arg(long, default_value_t = 0)]
    pub from_code: usize,
    /// Code index of the end shape code: interpolate codes with a fixed type.
    #[arg(long)]
    pub to_code: Option<usize>,
    /// Number of steps, both ends included.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, short)]
    pub out: PathBuf,
    /// Do not write strip.png (every step rendered from the front, side by side).
    #[arg(long)]
    pub no_strip: bool,
    #[command(flatten)]
    pub subject: SubjectArgs,
}

pub fn run_template(a: TemplateCmdArgs) -> Result<ExitCode> {
    let d = a.type_;
    a.template.options()?;
    let m = a.template.load()?;
    let tt = a.template.template(&m, &d)?;
    let written = match &tt.conforming {
        Some(c) => {
            let provenance = crate::export::Provenance::Template {
                model_fingerprint: m.fingerprint.clone(),
                diagnosis: d.to_string(),
            };
            crate::export::write_conforming(&a.out, c, &OutputOptions::default(), &provenance)?
        }
        None => write_outputs(&a.out, &tt.structures, &OutputOptions::default())?,
    };
    crate::labelmap::nifti::write_label_map(
        &a.out.join("template.nii.gz"),
        &tt.label_map,
        crate::base::anatomy::LabelConvention::ImageChd,
    )?;
    let report = tt.report(&m)?;
    crate::base::fsutil::write_atomic(
        &a.out.join("report.json"),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    out!("{}", crate::volume::validate::table(&report.validation));
    outln!(
        "template {d} (its label map, largest components, is diagnosed {}): wrote {} files to {} (report.json, template.nii.gz)",
        report.diagnosis_of_template,
        written.len() + 2,
        a.out.display()
    );
    Ok(if report.validation.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// Manifest rows of records, judged by the default gates (those of `validate`).
fn rows(records: &[SubjectRecord]) -> Vec<ManifestRow> {
    let gates = crate::cohort::config::Gates::default();
    records
        .iter()
        .map(|r| ManifestRow::from_record(r, &gates))
        .collect()
}

/// Writes `<name>.json` (all records) and `<name>.csv` (one manifest row each).
fn write_summary(out: &Path, records: &[SubjectRecord], name: &str) -> Result<()> {
    crate::base::fsutil::write_atomic(
        &out.join(format!("{name}.json")),
        &serde_json::to_vec_pretty(records)?,
    )?;
    crate::base::fsutil::write_atomic(
        &out.join(format!("{name}.csv")),
        manifest::csv(&rows(records)).as_bytes(),
    )?;
    Ok(())
}

pub fn run_generate(a: GenerateArgs) -> Result<ExitCode> {
    let types = &a.types;
    generate::check_subject_count(a.n.checked_mul(types.len()), "--n times the types")?;
    if a.first.checked_add(a.n).is_none() {
        bail!(
            "--first {} with --n {} runs past the largest code index ({})",
            a.first,
            a.n,
            usize::MAX
        );
    }
    let opts = a.subject.options(a.seed)?;
    let m = a.template.load_checked(&opts)?;
    for d in types {
        for i in a.first..a.first + a.n {
            generate::own_subject_dir(&a.out.join(generate::subject_name(d, i)))?;
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let clock = Instant::now();
    let mut records = Vec::new();
    for d in types {
        let tt = a.template.template(&m, d)?;
        for i in a.first..a.first + a.n {
            let r = generate::generate_subject(&m, &tt, &opts, i, &a.out)
                .with_context(|| format!("subject {}", generate::subject_name(d, i)))?;
            outln!("{}", generate::record_line(&r));
            records.push(r);
        }
    }
    write_summary(&a.out, &records, "manifest")?;
    out!("{}", manifest::type_table(&rows(&records)));
    let failed = records.iter().filter(|r| !r.passed).count();
    let matched = records.iter().filter(|r| r.diagnosis_matches).count();
    outln!(
        "{} subjects in {:.1} s: {} passed the gates, {failed} failed; {matched} diagnosed as requested; {}/manifest.{{csv,json}}",
        records.len(),
        clock.elapsed().as_secs_f64(),
        records.len() - failed,
        a.out.display()
    );
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

pub fn run_interpolate(a: InterpolateArgs) -> Result<ExitCode> {
    if a.steps < 2 {
        bail!("--steps must be at least 2 (both ends are included)");
    }
    if a.to_type.is_some() == a.to_code.is_some() {
        bail!("give exactly one of --to-type (type interpolation, fixed code) and --to-code (code interpolation, fixed type)");
    }
    let from = a.from_type;
    let opts = a.subject.options(a.seed)?;
    let m = a.template.load_checked(&opts)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let code_a = flow::shape_code(&m, &opts.code, a.seed, a.from_code)?;
    let mut records = Vec::new();
    for k in 0..a.steps {
        let t = k as f32 / (a.steps - 1) as f32;
        let (d, code) = match (&a.to_type, a.to_code) {
            (Some(to), _) => (from.lerp(to, t), code_a.shallow_clone()),
            (None, Some(j)) => {
                let code_b = flow::shape_code(&m, &opts.code, a.seed, j)?;
                (from, &code_a * (1.0 - t as f64) + code_b * t as f64)
            }
            _ => unreachable!("checked above"),
        };
        let tt = a.template.template(&m, &d)?;
        let subject = generate::Subject {
            template: &tt,
            code: &code,
            index: k,
            name: &format!("step_{k:02}"),
        };
        let r = generate::generate_subject_with_code(&m, &opts, &subject, &a.out)?;
        outln!(
            "step {k} (t = {t:.2}, type {d}): {}",
            generate::record_line(&r)
        );
        records.push(r);
    }
    write_summary(&a.out, &records, "interpolation")?;
    if !a.no_strip {
        let entries: Vec<(String, String)> = records
            .iter()
            .map(|r| (r.subject.clone(), r.requested.to_string()))
            .collect();
        let title = format!("interpolation, {} steps, anterior view", records.len());
        let p = sheet::write_sheet(
            &a.out,
            &entries,
            &m.config.mapping,
            entries.len(),
            &title,
            "strip.png",
        )?;
        outln!("strip: {}", p.display());
    }
    outln!(
        "{} steps written to {} (interpolation.{{csv,json}})",
        records.len(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct FitArgs {
    /// Model directory written by `chdmesh train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Label map of the anatomy to fit (all seven structures).
    pub file: PathBuf,
    #[arg(long, default_value = "imagechd")]
    pub labels: crate::base::anatomy::LabelConvention,
    /// Its CHD type, e.g. VSD+PuA.
    #[arg(long)]
    pub diagnosis: Diagnosis,
    /// Output folder: codes.safetensors, fit_log.csv, reconstruction.nii.gz (+ s0 without correction).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Adam steps on the codes (the networks stay frozen).
    #[arg(long, default_value_t = 260)]
    pub iterations: usize,
    /// Points drawn from the map for each step (fresh every step).
    #[arg(long, default_value_t = 32768)]
    pub points: usize,
    /// Adam's learning rate on the codes.
    #[arg(long, default_value_t = 0.01)]
    pub lr: f64,
    /// Nodes per axis of the fitted codes (4 as in training; 8 as the paper's Table 3).
    #[arg(long, default_value_t = 4)]
    pub code_res: i64,
    /// Seed of the point sampling and of the codes' start.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// translate: the map's heart centred on the model's cube; similarity: also scaled
    /// to the volume of the model's type template, by x0.2 to x5 (the reconstruction is
    /// written on the map's own grid either way, and placement.json records the placement).
    #[arg(long, value_enum, default_value_t = crate::model::fit::Placement::default())]
    pub placement: crate::model::fit::Placement,
    /// Also write the fitted heart's patient-specific mesh into OUT/mesh/: its type's
    /// template pushed by the fitted codes, in the map's frame and on its grid (what
    /// `generate --code file:OUT/codes.safetensors` writes), with the exports asked for.
    #[arg(long)]
    pub mesh: bool,
    #[command(flatten)]
    pub exports: crate::cli::args::ExportArgs,
    /// Template cache folder for --mesh (default: generate's).
    #[arg(long)]
    pub cache: Option<PathBuf>,
}

impl FitArgs {
    /// The `generate` run of `--mesh`: one subject of the fitted type from the
    /// fit's codes, with the template stage's defaults, into `OUT/mesh`.
    fn mesh_run(&self) -> GenerateArgs {
        let codes = self.out.join(crate::model::fit::FOLDER_FILES[0]);
        GenerateArgs {
            template: TemplateArgs {
                model: self.model.clone(),
                coarse: 32,
                levels: 2,
                target_edge: 2.0,
                volume: crate::volume::conforming::VolumeKind::Conforming,
                cache: self.cache.clone(),
            },
            types: vec![self.diagnosis],
            n: 1,
            seed: 0,
            first: 0,
            out: self.out.join("mesh"),
            subject: SubjectArgs {
                code: CodeSource::File(codes),
                sigma: 1.0,
                raster_spacing: 1.25,
                exports: self.exports.clone(),
                reject_inverted: false,
                retetrahedralize: false,
                caps: CapPlanes::Flat,
                image: None,
                model_frame: false,
            },
        }
    }
}

pub fn run_fit(a: FitArgs) -> Result<ExitCode> {
    use crate::model::fit;
    let clock = Instant::now();
    let opts = fit::FitOptions {
        iterations: a.iterations,
        lr: a.lr,
        points: a.points,
        code_res: a.code_res,
        seed: a.seed,
    };
    opts.check()?;
    let exports = a.exports.outputs();
    if !a.mesh && exports != Default::default() {
        bail!("the export flags of fit apply to its mesh: add --mesh");
    }
    crate::volume::check_exports(
        &exports,
        Some(crate::volume::conforming::VolumeKind::Conforming),
    )
    .map_err(in_flags)?;
    if a.mesh {
        // Refused now, not after the fit.
        let run = a.mesh_run();
        generate::own_subject_dir(&run.out.join(generate::subject_name(&a.diagnosis, 0)))?;
    }
    let map = crate::labelmap::nifti::read_label_map(&a.file, a.labels)?;
    let m = checkpoint::load(&a.model)?;
    let every = (opts.iterations / 10).max(1);
    let progress = |p: fit::FitProgress| match p {
        fit::FitProgress::Stage(what) => {
            eprintln!("fit: {what} ({:.0} s)", clock.elapsed().as_secs_f64())
        }
        fit::FitProgress::Iteration(i, loss) if (i + 1) % every == 0 => eprintln!(
            "fit: iteration {}/{}, loss {loss:.5} ({:.0} s)",
            i + 1,
            opts.iterations,
            clock.elapsed().as_secs_f64()
        ),
        fit::FitProgress::Iteration(..) => {}
    };
    let fitted = fit::fit_to_folder(
        &m,
        &map,
        &a.diagnosis,
        &opts,
        a.placement,
        &a.out,
        &progress,
    )
    .with_context(|| format!("fitting {}", a.file.display()))?;
    let (r, p) = (&fitted.result, &fitted.placement);
    let placed = match p.placement {
        fit::Placement::Similarity => format!("scaled x{:.3} to the type template", p.scale),
        fit::Placement::Translate => "moved, not scaled".to_string(),
    };
    outln!(
        "fitted {} ({}, {placed}) in {:.1} s: loss {:.5} -> {:.5}; wrote {}/{}",
        a.file.display(),
        a.diagnosis,
        clock.elapsed().as_secs_f64(),
        r.losses.first().copied().unwrap_or(f64::NAN),
        r.losses.last().copied().unwrap_or(f64::NAN),
        a.out.display(),
        fit::FOLDER_FILES.join(", ")
    );
    if a.mesh {
        return run_generate(a.mesh_run());
    }
    Ok(ExitCode::SUCCESS)
}
