//! `chdmesh phantom`: the synthetic CHD phantom cohort.

use crate::base::anatomy::{Diagnosis, LabelConvention};
use crate::cli::progress_printer;
use crate::phantom::{self, CohortOptions};
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Args)]
pub(crate) struct PhantomArgs {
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
    /// shipped real CT heart, assets/anatomy/wh-1.25mm.nii.gz). Repeatable: subject i
    /// deforms the (i mod n)-th base, so a cohort spans several real hearts.
    #[arg(long, value_name = "MAP")]
    base: Vec<PathBuf>,
    /// Label convention of the bases: one for every --base, or one per --base in order.
    #[arg(long, default_value = "imagechd")]
    base_labels: Vec<LabelConvention>,
    /// Where the real style cuts a VSD.
    #[arg(long, value_enum, default_value_t = phantom::real::VsdSite::default())]
    vsd_site: phantom::real::VsdSite,
    /// How widely the real style varies the heart: population (size and proportions
    /// spread as in adults; references in src/phantom/real/population.rs) or narrow
    /// (every volume within 10 % of the base's; the shipped model's cohort, with
    /// --clinical-labels 0).
    #[arg(long, value_enum, default_value_t = phantom::real::COHORT_VARIATION)]
    variation: phantom::real::Variation,
    /// Share of the real style's subjects labelled as clinical label sets (MM-WHS) do:
    /// no atrial septum (unless the type has an ASD) and no RV wall beside the aortic
    /// root, the pools painted into contact (0 for none).
    #[arg(long, default_value_t = phantom::real::COHORT_CLINICAL_LABELS)]
    clinical_labels: f64,
    /// Share of the real style's subjects whose vessels stop short of the base's ends,
    /// each end by its own draw, as label protocols stop the caval veins and the aorta
    /// at different heights (0 for none; src/phantom/real/vessels.rs).
    #[arg(long, default_value_t = phantom::real::COHORT_TRIMMED_VESSELS)]
    trimmed_vessels: f64,
    /// Strength of the real style's random deformations (1: the training cohort's
    /// range; 2 or more: strong deformations, for judging how a model generalises).
    #[arg(long, default_value_t = 1.0)]
    deformation: f64,
}

/// The bases given (the shipped heart when none), each with its convention.
fn bases(
    files: Vec<PathBuf>,
    labels: &[LabelConvention],
) -> Result<Vec<phantom::real::BaseChoice>> {
    if files.is_empty() {
        return Ok(vec![phantom::real::BaseChoice::Shipped]);
    }
    if labels.len() != 1 && labels.len() != files.len() {
        bail!(
            "--base-labels is given {} times for {} --base maps: give it once for all, or once per map",
            labels.len(),
            files.len()
        );
    }
    Ok(files
        .into_iter()
        .enumerate()
        .map(|(i, p)| phantom::real::BaseChoice::File(p, labels[i.min(labels.len() - 1)]))
        .collect())
}

pub(crate) fn run_phantom(a: PhantomArgs) -> Result<ExitCode> {
    if a.size < 16 || a.spacing.is_nan() || a.spacing <= 0.0 {
        bail!(
            "--size must be at least 16 and --spacing positive (got {} and {})",
            a.size,
            a.spacing
        );
    }
    crate::labelmap::check_grid([a.size; 3], "the phantom grid", "--size")?;
    if !a.base.is_empty() && a.style != phantom::PhantomStyle::Real {
        bail!("--base is a base anatomy for --style real");
    }
    let opts = CohortOptions {
        style: a.style,
        bases: bases(a.base, &a.base_labels)?,
        shape: phantom::real::ShapeOptions {
            vsd_site: a.vsd_site,
            variation: a.variation,
            clinical_labels: a.clinical_labels,
            trimmed_vessels: a.trimmed_vessels,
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
    let written = phantom::write_cohort(&a.out, &opts, &progress_printer("phantom"))
        .map_err(crate::cli::in_flags)?;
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
