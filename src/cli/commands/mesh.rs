//! `chdmesh mesh`: a segmentation meshed, validated and written.

use crate::base::fsutil::{write_dir_atomically, ExistingDir};
use crate::cli::{in_flags, LabelsArg};
use crate::generate::segmentation::{self, Place, VolumeEngine};
use crate::mesh;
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
    volume: Option<crate::volume::conforming::VolumeKind>,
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
    /// Mesh a map that `diagnose` calls "not a heart" (a structure absent or
    /// degenerate) anyway; report.json and info.json say what it lacks.
    #[arg(long)]
    allow_partial: bool,
    /// Write into --out even if it holds files an earlier `mesh` did not write
    /// (they may be overwritten).
    #[arg(long)]
    force: bool,
}

pub(crate) fn run_mesh(a: MeshArgs) -> Result<ExitCode> {
    per_structure::check_mesh_options(a.target_edge, a.smooth_mm, a.taubin).map_err(in_flags)?;
    let started = Instant::now();
    use crate::volume::conforming::VolumeKind;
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
            VolumeEngine::Conforming(crate::volume::conforming::ConformingOptions {
                edge_mm: a.target_edge,
                ..Default::default()
            })
        }
        (VolumeKind::PerStructure, _) => {
            VolumeEngine::PerStructure(per_structure::MeshingOptions {
                smooth_mm: a.smooth_mm,
                taubin_iterations: a.taubin,
                target_edge_mm: a.target_edge,
                tetrahedralize: !a.no_volume,
                ..per_structure::MeshingOptions::default()
            })
        }
    };
    let outputs = mesh::io::OutputOptions {
        stl: a.stl,
        svmp: a.svmp,
        gmsh: a.gmsh,
        opencarp: a.opencarp,
        fibres: a.fibres,
    };
    crate::volume::check_exports(&outputs, (!a.no_volume).then_some(kind)).map_err(in_flags)?;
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
    let missing = match crate::diagnose::read_heart(&map) {
        crate::base::anatomy::Reading::Heart(_) => Vec::new(),
        not_a_heart @ crate::base::anatomy::Reading::NotAHeart(_) if !a.allow_partial => {
            eprintln!(
                "gate failed: {} is {not_a_heart} by `chdmesh diagnose` (see its notes): nothing meshed; \
                 --allow-partial meshes it anyway",
                a.file.display()
            );
            return Ok(ExitCode::from(2));
        }
        crate::base::anatomy::Reading::NotAHeart(missing) => {
            let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
            eprintln!(
                "warning: {}: not a heart ({} absent or degenerate), meshed as asked (--allow-partial)",
                a.file.display(),
                names.join(", ")
            );
            missing
        }
    };
    let request = segmentation::SegmentationMeshing {
        input: &a.file,
        labels: a.labels.labels,
        engine,
        outputs,
        missing,
        started,
    };
    let shown = a.out.as_path();
    let meshed = if a.force {
        // In place: files of an earlier run may be overwritten, others kept.
        segmentation::mesh_segmentation(&map, &request, &Place { dir: shown, shown })
    } else {
        // Written whole: a failure leaves the folder as it was.
        write_dir_atomically(
            shown,
            ExistingDir::Replace {
                check: Some(&segmentation::own_mesh_dir),
            },
            |dir| segmentation::mesh_segmentation(&map, &request, &Place { dir, shown }),
        )
    };
    let segmentation::MeshedSegmentation {
        report,
        files,
        warnings,
    } = meshed.with_context(|| format!("meshing {}", a.file.display()))?;
    for w in &warnings {
        eprintln!("warning: {}: {w}", a.file.display());
    }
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
