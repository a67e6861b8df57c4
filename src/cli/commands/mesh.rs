//! `chdmesh mesh`: a segmentation meshed, validated and written.

use crate::base::anatomy::{Reading, Structure};
use crate::base::fsutil::{write_dir_atomically, ExistingDir};
use crate::cli::{in_flags, LabelsArg};
use crate::generate::segmentation::{self, Place, VolumeEngine};
use crate::labelmap::LabelMap;
use crate::mesh;
use crate::volume::conforming::caps::{Vessel, WALL_VESSELS};
use crate::volume::conforming::domains::PassageChoice;
use crate::volume::conforming::{ConformingOptions, Openings, VolumeKind};
use crate::volume::{per_structure, validate};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Args)]
pub(crate) struct MeshArgs {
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
    volume: Option<VolumeKind>,
    /// Surfaces only (per-structure surfaces, no volume meshes).
    #[arg(long)]
    no_volume: bool,
    #[command(flatten)]
    exports: crate::cli::args::ExportArgs,
    /// Which pool interfaces are open to flow in the fluid: auto (as `diagnose` reads
    /// the map: its valves, and a VSD or ASD where it reads one), none (the valves only,
    /// no shunt), or a list of pairs that must touch in the map, such as
    /// LV|LA,RV|RA,LV|Ao,RV|PA. A passage open on weak evidence is a warning; each
    /// passage's evidence is in info.json and report.json.
    #[arg(long, default_value = "auto", value_parser = parse_passages)]
    passages: PassageChoice,
    /// Vessels to cap on the chamber wall where the map shows no free end of them (a
    /// segmentation that stops its veins at the atrium): a disc of the vessel's expected
    /// size where it enters. LPV and RPV (one cap for each side's pulmonary veins), SVC,
    /// IVC; comma-separated. A vessel whose end the map does show is capped there.
    #[arg(long, value_delimiter = ',', value_parser = parse_wall_vessel)]
    cap_at: Vec<Vessel>,
    /// Mesh a map that `diagnose` calls "not a heart" (a structure absent or
    /// degenerate) anyway; report.json and info.json say what it lacks.
    #[arg(long)]
    allow_partial: bool,
    /// Write into --out even if it holds files an earlier `mesh` did not write
    /// (they may be overwritten).
    #[arg(long)]
    force: bool,
}

impl MeshArgs {
    /// The volume asked for (`None`: surfaces only) and how to build it.
    fn engine(&self) -> Result<(Option<VolumeKind>, VolumeEngine)> {
        let kind = self.volume.unwrap_or(if self.no_volume {
            VolumeKind::PerStructure
        } else {
            VolumeKind::Conforming
        });
        if kind == VolumeKind::PerStructure && self.passages != PassageChoice::Auto {
            bail!("--passages needs the conforming volume (per-structure volumes have no shared fluid)");
        }
        if kind == VolumeKind::PerStructure && !self.cap_at.is_empty() {
            bail!("--cap-at needs the conforming volume (per-structure volumes have no caps)");
        }
        let engine = match (kind, self.no_volume) {
            (VolumeKind::Conforming, true) => {
                bail!("--no-volume needs --volume per-structure (the conforming mesher meshes volumes)")
            }
            (VolumeKind::Conforming, false) => VolumeEngine::Conforming(ConformingOptions {
                edge_mm: self.target_edge,
                ..Default::default()
            }),
            (VolumeKind::PerStructure, _) => {
                VolumeEngine::PerStructure(per_structure::MeshingOptions {
                    smooth_mm: self.smooth_mm,
                    taubin_iterations: self.taubin,
                    target_edge_mm: self.target_edge,
                    tetrahedralize: !self.no_volume,
                    ..per_structure::MeshingOptions::default()
                })
            }
        };
        Ok(((!self.no_volume).then_some(kind), engine))
    }

    fn outputs(&self) -> mesh::io::OutputOptions {
        self.exports.outputs()
    }

    /// The heart gate: what the map lacks (empty for a heart), or `None`
    /// when it is not a heart and meshing it was not asked for (said here).
    fn heart_gate(&self, map: &LabelMap) -> Option<Vec<Structure>> {
        match crate::diagnose::read_heart(map) {
            Reading::Heart(_) | Reading::Uncertain(..) => Some(Vec::new()),
            not_a_heart @ Reading::NotAHeart(_) if !self.allow_partial => {
                eprintln!(
                    "gate failed: {} is {not_a_heart} by `chdmesh diagnose` (see its notes): nothing meshed; \
                     --allow-partial meshes it anyway",
                    self.file.display()
                );
                None
            }
            Reading::NotAHeart(missing) => {
                let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
                eprintln!(
                    "warning: {}: not a heart ({} absent or degenerate), meshed as asked (--allow-partial)",
                    self.file.display(),
                    names.join(", ")
                );
                Some(missing)
            }
        }
    }
}

/// Meshes into `--out`: written whole (a failure leaves the folder as it
/// was), or in place with `--force` (files of an earlier run may be
/// overwritten, others kept).
fn write_mesh(
    a: &MeshArgs,
    map: &LabelMap,
    request: &segmentation::SegmentationMeshing,
) -> Result<segmentation::MeshedSegmentation> {
    let shown = a.out.as_path();
    let meshed = if a.force {
        segmentation::mesh_segmentation(map, request, &Place { dir: shown, shown })
    } else {
        write_dir_atomically(
            shown,
            ExistingDir::Replace {
                check: Some(&segmentation::own_mesh_dir),
            },
            |dir| segmentation::mesh_segmentation(map, request, &Place { dir, shown }),
        )
    };
    meshed.with_context(|| format!("meshing {}", a.file.display()))
}

pub(crate) fn run_mesh(a: MeshArgs) -> Result<ExitCode> {
    per_structure::check_mesh_options(a.target_edge, a.smooth_mm, a.taubin).map_err(in_flags)?;
    let started = Instant::now();
    let (builds, engine) = a.engine()?;
    let outputs = a.outputs();
    crate::volume::check_exports(&outputs, builds).map_err(in_flags)?;
    if !a.force {
        segmentation::own_mesh_dir(&a.out).map_err(|e| anyhow::anyhow!("{e} (or pass --force)"))?;
    }
    let map = a.labels.read(&a.file)?;
    let (edge_mm, smooth_mm) = match &engine {
        VolumeEngine::Conforming(o) => (o.edge_mm, 0.0),
        VolumeEngine::PerStructure(o) => (o.target_edge_mm, o.smooth_mm),
    };
    per_structure::check_mesh_budget(&map, edge_mm, smooth_mm)
        .with_context(|| format!("meshing {}", a.file.display()))?;
    let Some(missing) = a.heart_gate(&map) else {
        return Ok(ExitCode::from(2));
    };
    let request = segmentation::SegmentationMeshing {
        input: &a.file,
        labels: a.labels.labels,
        engine,
        openings: Openings {
            passages: a.passages.clone(),
            wall_caps: a.cap_at.clone(),
        },
        outputs,
        missing,
        started,
    };
    let meshed = write_mesh(&a, &map, &request)?;
    for w in &meshed.warnings {
        eprintln!("warning: {}: {w}", a.file.display());
    }
    out!("{}", validate::table(&meshed.report));
    let uncapped: Vec<&str> = meshed
        .uncapped
        .iter()
        .filter(|v| !a.cap_at.contains(v))
        .map(|v| v.base_name())
        .collect();
    if !uncapped.is_empty() {
        eprintln!(
            "--cap-at {} cuts them on the chamber wall",
            uncapped.join(",")
        );
    }
    let flow_failed = meshed
        .report
        .gates
        .iter()
        .any(|g| g.name == validate::FLOW_GATE && !g.passed);
    if flow_failed {
        eprintln!(
            "the fluid cannot carry flow as it is (info.json fluid_regions): --cap-at caps vessels that \
             end at the chamber wall, and --passages opens or closes passages between pools"
        );
    }
    outln!(
        "wrote {} files to {} in {:.1} s (report.json)",
        meshed.files,
        a.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(if meshed.report.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn parse_passages(s: &str) -> std::result::Result<PassageChoice, String> {
    s.parse()
        .map_err(|e: crate::base::error::Error| e.to_string())
}

fn parse_wall_vessel(s: &str) -> std::result::Result<Vessel, String> {
    WALL_VESSELS
        .into_iter()
        .find(|v| v.base_name().eq_ignore_ascii_case(s.trim()))
        .ok_or_else(|| format!("'{s}' is not a vessel capped on the wall (LPV, RPV, SVC or IVC)"))
}
