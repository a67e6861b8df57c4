//! The `chdmesh mesh` recipe: a segmentation meshed (conforming or per
//! structure), validated and written with `report.json`.

use crate::base::anatomy::Structure;
use crate::base::error::Result;
use crate::export::per_structure::write_outputs;
use crate::labelmap::LabelMap;
use crate::mesh::io::OutputOptions;
use crate::mesh::TriMesh;
use crate::volume::per_structure::{check_mesh_budget, mesh_label_map, MeshingOptions};

/// How `chdmesh mesh` builds the volume.
#[derive(Clone, Debug)]
pub enum VolumeEngine {
    /// One conforming multi-domain mesh (CGAL Mesh_3), the default.
    Conforming(crate::volume::conforming::ConformingOptions),
    /// Each structure on its own: remeshed surface and TetGen volume.
    PerStructure(MeshingOptions),
}

/// `chdmesh mesh`: a segmentation, how it was read and what to write.
pub struct SegmentationMeshing<'a> {
    pub input: &'a std::path::Path,
    pub labels: crate::base::anatomy::LabelConvention,
    pub engine: VolumeEngine,
    pub outputs: OutputOptions,
    /// When the command started (the report's `seconds`).
    pub started: std::time::Instant,
}

/// Meshes a segmentation into `out`: the files of [`write_outputs`], the
/// validation of all its surfaces together, and `report.json` (inputs,
/// per-structure volumes and counts, the validation, the files). Returns
/// the validation and how many files were written.
pub fn mesh_segmentation(
    map: &LabelMap,
    req: &SegmentationMeshing,
    out: &std::path::Path,
) -> Result<(crate::volume::validate::ValidationReport, usize)> {
    use crate::volume::validate;
    let options = match &req.engine {
        VolumeEngine::PerStructure(o) => o,
        VolumeEngine::Conforming(o) => {
            check_mesh_budget(map, o.edge_mm, 0.0)?;
            return mesh_segmentation_conforming(map, req, o, out);
        }
    };
    check_mesh_budget(map, options.target_edge_mm, options.smooth_mm)?;
    let meshes = mesh_label_map(map, options)?;
    let written = write_outputs(out, &meshes, &req.outputs)?;
    let surfaces: Vec<TriMesh> = meshes.iter().map(|m| m.surface.clone()).collect();
    let vopts = validate::ValidateOptions {
        tetrahedralize: options.tetrahedralize,
        ..validate::ValidateOptions::default()
    };
    let report = validate::validate_surface(
        &out.join("surfaces.vtp").display().to_string(),
        &TriMesh::merge(&surfaces),
        &vopts,
    )?;
    let volumes: Vec<serde_json::Value> = meshes
        .iter()
        .map(|m| {
            serde_json::json!({
                "structure": m.structure.name(),
                "mask_volume_ml": m.mask_volume_ml,
                "surface_volume_ml": m.surface.signed_volume() / 1000.0,
                "vertices": m.surface.vertices.len(),
                "faces": m.surface.triangles.len(),
                "tets": m.volume.as_ref().map(|v| v.tets.len()),
                "timings": m.timings,
            })
        })
        .collect();
    let json = serde_json::json!({
        "input": req.input.display().to_string(),
        "labels": req.labels.to_string(),
        "engine": "per-structure",
        "smooth_mm": options.smooth_mm,
        "target_edge_mm": options.target_edge_mm,
        "structures": volumes,
        "validation": report,
        "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "seconds": req.started.elapsed().as_secs_f64(),
    });
    crate::base::fsutil::write_atomic(
        &out.join("report.json"),
        &serde_json::to_vec_pretty(&json)?,
    )?;
    Ok((report, written.len() + 1))
}

/// [`mesh_segmentation`] with the conforming mesher: the files of
/// [`crate::export::write_conforming`], the validation of the whole
/// complex, and `report.json` (per-structure mesh and voxel volumes, the
/// structures lost, the patches and their areas, Mesh_3's stages).
fn mesh_segmentation_conforming(
    map: &LabelMap,
    req: &SegmentationMeshing,
    opts: &crate::volume::conforming::ConformingOptions,
    out: &std::path::Path,
) -> Result<(crate::volume::validate::ValidationReport, usize)> {
    use crate::volume::conforming;
    let c = conforming::mesh_label_map(map, opts)?;
    let provenance = crate::export::Provenance::Segmentation {
        input: req.input.display().to_string(),
        labels: req.labels.to_string(),
    };
    let written = crate::export::write_conforming(out, &c.mesh, &req.outputs, &provenance)?;
    let report = crate::volume::validate::validate_conforming(
        &out.join("volume.vtu").display().to_string(),
        &c.mesh,
        &crate::volume::validate::ValidateOptions::default(),
    )?;
    let mesh_ml = c.mesh.structure_volumes_ml();
    let volumes: Vec<serde_json::Value> = Structure::ALL
        .iter()
        .filter(|s| c.voxel_ml[s.label() as usize] + c.cleaned_ml[s.label() as usize] > 0.0)
        .map(|s| {
            let l = s.label() as usize;
            serde_json::json!({
                "structure": s.name(),
                "mask_volume_ml": c.voxel_ml[l],
                "removed_by_cleaning_ml": c.cleaned_ml[l],
                "cut_by_caps_ml": c.caps.cut_ml[l],
                "floating_islands_ml": c.islands.ml[l],
                "mesh_volume_ml": mesh_ml[l],
                "relative_difference": mesh_ml[l] / c.voxel_ml[l] - 1.0,
                "tets": c.mesh.volume.regions.iter().filter(|&&r| r as usize == l).count(),
            })
        })
        .collect();
    let json = serde_json::json!({
        "input": req.input.display().to_string(),
        "labels": req.labels.to_string(),
        "engine": "conforming",
        "options": opts.key_text(),
        "structures": volumes,
        "lost": c.lost.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "pinches_repaired": c.pinches,
        "slivers": c.slivers,
        "floating_islands": c.islands,
        "patches": conforming::patch_table(&c.mesh),
        "caps": c.caps,
        "cap_shapes": c.cap_shapes,
        "mesh_3": c.log,
        "validation": report,
        "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "seconds": req.started.elapsed().as_secs_f64(),
    });
    crate::base::fsutil::write_atomic(
        &out.join("report.json"),
        &serde_json::to_vec_pretty(&json)?,
    )?;
    Ok((report, written.len() + 1))
}
