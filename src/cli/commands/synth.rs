//! `chdmesh synth-image` and `chdmesh nnunet-export`: thin layers over
//! [`crate::synth`].

use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::cli::LabelsArg;
use crate::synth::nnunet::{self, ExportOptions};
use crate::synth::tissue::ContrastPhase;
use crate::synth::{self, ImageMode, SynthOptions};

/// The appearance options of an image.
#[derive(Args, Clone)]
pub struct AppearanceArgs {
    /// Appearance model: ct (contrast-enhanced cardiac CT, int16 HU) or random
    /// (domain randomisation: random contrasts, bias, blur, resolution and noise).
    #[arg(long, default_value = "ct")]
    pub mode: ImageMode,
    /// Image seed: the same map, options and seed give the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Contrast phase (ct): biphasic (both sides enhanced), arterial (right heart
    /// washed out by a saline chaser) or venous (both moderate).
    #[arg(long, default_value = "biphasic")]
    pub phase: ContrastPhase,
    /// FWHM of the scanner's point-spread function (mm).
    #[arg(long, default_value_t = 1.0)]
    pub psf_fwhm: f64,
    /// Slice thickness along the superior axis (mm; default: the grid's spacing).
    #[arg(long)]
    pub slice_thickness: Option<f64>,
    /// Standard deviation of the scanner noise (HU).
    #[arg(long, default_value_t = 25.0)]
    pub noise: f64,
}

impl AppearanceArgs {
    pub fn options(&self) -> Result<SynthOptions> {
        let o = SynthOptions {
            mode: self.mode,
            seed: self.seed,
            phase: self.phase,
            psf_fwhm_mm: self.psf_fwhm,
            slice_mm: self.slice_thickness,
            noise_hu: self.noise,
            ..SynthOptions::default()
        };
        o.check()?;
        Ok(o)
    }
}

#[derive(Args)]
pub struct SynthImageArgs {
    /// Label map (.nii / .nii.gz).
    pub file: PathBuf,
    #[command(flatten)]
    pub labels: LabelsArg,
    /// Output image (.nii.gz): the label map's grid and affine.
    #[arg(long, short)]
    pub output: PathBuf,
    #[command(flatten)]
    pub appearance: AppearanceArgs,
    /// Also write what was drawn (tissue means, scanner settings) as JSON here.
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// An output file's folder must exist: a clear error before any work.
pub fn check_output_folder(path: &Path) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(p) = parent.filter(|p| !p.is_dir()) {
        bail!(
            "cannot write {}: the folder {} does not exist",
            path.display(),
            p.display()
        );
    }
    Ok(())
}

pub fn run_synth_image(a: SynthImageArgs) -> Result<ExitCode> {
    let opts = a.appearance.options()?;
    check_output_folder(&a.output)?;
    crate::base::fsutil::refuse_input_as_output(&[&a.file], &a.output)?;
    if let Some(r) = &a.record {
        check_output_folder(r)?;
        crate::base::fsutil::refuse_input_as_output(&[&a.file, &a.output], r)?;
    }
    let map = a.labels.read(&a.file)?;
    let t = Instant::now();
    let image = synth::synthesize(&map, &opts, "")
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.file.display()))?;
    let made = t.elapsed().as_secs_f64();
    image.write(&a.output)?;
    if let Some(r) = &a.record {
        crate::base::fsutil::write_atomic(r, &serde_json::to_vec_pretty(&image.appearance)?)?;
    }
    outln!(
        "wrote {} ({:?}, {} seed {}) in {made:.2} s",
        a.output.display(),
        image.dims,
        opts.mode,
        opts.seed
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct NnunetExportArgs {
    /// Dataset folder to create, named DatasetXXX_Name (e.g. nnUNet_raw/Dataset042_CHD).
    #[arg(long, short)]
    pub out: PathBuf,
    /// A phantom cohort folder (labels/*.nii.gz, diagnosis.csv); repeatable.
    #[arg(long)]
    pub phantoms: Vec<PathBuf>,
    /// A generated run (`generate`/`cohort` output: <subject>/labels.nii.gz, record.json);
    /// repeatable. Subjects whose label map is not diagnosed as their type are left out.
    #[arg(long)]
    pub generated: Vec<PathBuf>,
    /// Export only the first N cases (phantoms first, then generated subjects).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Smallest field of view per axis (mm): label maps are padded with background to it.
    #[arg(long, default_value_t = 160.0)]
    pub fov_mm: f64,
    #[command(flatten)]
    pub appearance: AppearanceArgs,
}

pub fn run_nnunet_export(a: NnunetExportArgs) -> Result<ExitCode> {
    let opts = ExportOptions {
        synth: a.appearance.options()?,
        fov_mm: a.fov_mm,
    };
    nnunet::check_dataset_name(&a.out)?;
    if a.phantoms.is_empty() && a.generated.is_empty() {
        bail!("nnunet-export needs --phantoms DIR or --generated DIR (or both)");
    }
    let mut cases = Vec::new();
    for d in &a.phantoms {
        cases.extend(nnunet::phantom_cases(d)?);
    }
    for d in &a.generated {
        let (found, skipped) = nnunet::generated_cases(d)?;
        for (name, why) in &skipped {
            eprintln!("chdmesh: {}: left out: {why}", d.join(name).display());
        }
        cases.extend(found);
    }
    if let Some(n) = a.limit {
        cases.truncate(n);
    }
    let s = nnunet::export(&a.out, &cases, &opts).map_err(crate::cli::in_flags)?;
    outln!(
        "wrote {} cases to {} ({} images, {:.2} s per case): dataset.json, imagesTr, labelsTr, cases.csv, appearance.json",
        s.cases,
        a.out.display(),
        opts.synth.mode,
        s.seconds_per_image
    );
    Ok(ExitCode::SUCCESS)
}
