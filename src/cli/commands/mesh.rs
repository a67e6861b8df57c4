//! `chdmesh mesh`: a segmentation meshed, validated and written.

use crate::cli::LabelsArg;
use crate::generate::segmentation::{self, VolumeEngine};
use crate::mesh;
use crate::volume::{per_structure, validate};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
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
    /// Write into --out even if it holds files an earlier `mesh` did not write
    /// (they may be overwritten).
    #[arg(long)]
    force: bool,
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
    crate::base::fsutil::refuse_unknown_files(out, &known, "chdmesh mesh")
        .map_err(|e| anyhow::anyhow!("{e} (or pass --force)"))
}

pub(crate) fn run_mesh(a: MeshArgs) -> Result<ExitCode> {
    per_structure::check_mesh_options(a.target_edge, a.smooth_mm, a.taubin)?;
    let started = Instant::now();
    let map = a.labels.read(&a.file)?;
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
    let request = segmentation::SegmentationMeshing {
        input: &a.file,
        labels: a.labels.labels,
        engine,
        outputs: mesh::io::OutputOptions {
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
    let (report, files) = segmentation::mesh_segmentation(&map, &request, &a.out)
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
