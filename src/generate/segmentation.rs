//! The `chdmesh mesh` recipe: a segmentation meshed (conforming or per
//! structure), validated and written with `report.json`.

use std::path::Path;

use crate::base::anatomy::Structure;
use crate::base::error::Result;
use crate::export::per_structure::write_outputs;
use crate::labelmap::LabelMap;
use crate::mesh::io::OutputOptions;
use crate::mesh::TriMesh;
use crate::volume::conforming::{Conformed, Kept, LOST_SHARE_GATE};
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
    /// The passages the conforming mesh opens (the map's reading by default).
    pub openings: crate::volume::conforming::Openings,
    pub outputs: OutputOptions,
    /// The structures the map lacks (absent or degenerate by `diagnose`),
    /// meshed anyway on request; recorded in `report.json` and `info.json`.
    pub missing: Vec<Structure>,
    /// When the command started (the report's `seconds`).
    pub started: std::time::Instant,
}

/// What [`mesh_segmentation`] made: the validation (with the gates of
/// what the mesh kept of the map), how many files it wrote, and the
/// warnings the command says on stderr.
pub struct MeshedSegmentation {
    pub report: crate::volume::validate::ValidationReport,
    /// Vessels with no cap that a wall cap could give
    /// ([`crate::volume::conforming::caps::CapReport::missing`]).
    pub uncapped: Vec<crate::volume::conforming::caps::Vessel>,
    pub files: usize,
    pub warnings: Vec<String>,
}

/// Where [`mesh_segmentation`] writes (`dir`) and the folder its records
/// name (`shown`): the output folder itself, or a temporary folder that
/// becomes it when complete.
pub struct Place<'a> {
    pub dir: &'a Path,
    pub shown: &'a Path,
}

impl Place<'_> {
    /// A path under `dir` as it will be named under `shown`.
    fn name(&self, p: &Path) -> String {
        self.shown
            .join(p.strip_prefix(self.dir).unwrap_or(p))
            .display()
            .to_string()
    }
}

/// Meshes a segmentation into `out`: the files of [`write_outputs`], the
/// validation of all its surfaces together, and `report.json` (inputs,
/// per-structure volumes and counts, the validation, the files).
pub fn mesh_segmentation(
    map: &LabelMap,
    req: &SegmentationMeshing,
    place: &Place,
) -> Result<MeshedSegmentation> {
    let out = place.dir;
    use crate::volume::validate;
    let options = match &req.engine {
        VolumeEngine::PerStructure(o) => o,
        VolumeEngine::Conforming(o) => {
            check_mesh_budget(map, o.edge_mm, 0.0)?;
            return mesh_segmentation_conforming(map, req, o, place);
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
    let mut report = validate::validate_surface(
        &place.name(&out.join("surfaces.vtp")),
        &TriMesh::merge(&surfaces),
        &vopts,
    )?;
    let kept: Vec<Kept> = meshes
        .iter()
        .map(|m| {
            let meshed = m.surface.signed_volume() / 1000.0;
            Kept::of(m.structure, m.mask_volume_ml, m.cleaned_mask_ml, meshed)
        })
        .collect();
    report.gates.push(kept_gate(&kept));
    report.passed &= report.gates.last().is_some_and(|g| g.passed);
    let warnings: Vec<String> = kept.iter().filter(|k| k.warned()).map(|k| {
        let m = meshes.iter().find(|m| m.structure == k.structure).expect("one mesh per Kept");
        format!(
            "{}: the mesh lacks {:.1} % of its {:.1} mL of voxels: {:.1} mL in parts apart from its \
             largest component, and a {:.1} % shortfall of the meshed surface against the voxels kept",
            k.structure.name(),
            100.0 * k.lost_share(),
            m.mask_volume_ml,
            (m.mask_volume_ml - m.cleaned_mask_ml).max(0.0),
            100.0 * k.shortfall_share
        )
    }).collect();
    let structures = meshes
        .iter()
        .map(|m| PerStructureEntry {
            structure: m.structure.name(),
            mask_volume_ml: m.mask_volume_ml,
            cleaned_mask_ml: m.cleaned_mask_ml,
            surface_volume_ml: m.surface.signed_volume() / 1000.0,
            kept: kept.iter().find(|k| k.structure == m.structure).copied(),
            vertices: m.surface.vertices.len(),
            faces: m.surface.triangles.len(),
            tets: m.volume.as_ref().map(|v| v.tets.len()),
            timings: m.timings,
        })
        .collect();
    let detail = PerStructureDetail {
        smooth_mm: options.smooth_mm,
        target_edge_mm: options.target_edge_mm,
    };
    let made = Made {
        report,
        warnings,
        written,
        uncapped: Vec::new(),
    };
    finish(map, req, place, "per-structure", structures, detail, made)
}

/// [`mesh_segmentation`] with the conforming mesher: the files of
/// [`crate::export::write_conforming`], the validation of the whole
/// complex, and `report.json` (per-structure mesh and voxel volumes, the
/// structures lost, the patches and their areas, Mesh_3's stages).
fn mesh_segmentation_conforming(
    map: &LabelMap,
    req: &SegmentationMeshing,
    opts: &crate::volume::conforming::ConformingOptions,
    place: &Place,
) -> Result<MeshedSegmentation> {
    let out = place.dir;
    use crate::volume::conforming;
    let c = conforming::mesh_label_map_with(map, opts, &req.openings)?;
    let provenance = crate::export::Provenance::Segmentation {
        input: req.input.display().to_string(),
        labels: req.labels.to_string(),
        missing: req.missing.iter().map(|s| s.name().to_string()).collect(),
        passages: c.passage_evidence.clone(),
    };
    let written = crate::export::write_conforming(out, &c.mesh, &req.outputs, &provenance)?;
    let mut report = crate::volume::validate::validate_conforming(
        &place.name(&out.join("volume.vtu")),
        &c.mesh,
        &crate::volume::validate::ValidateOptions::default(),
    )?;
    let kept = c.kept();
    report.gates.push(kept_gate(&kept));
    if req.outputs.for_cfd() {
        report
            .gates
            .push(crate::volume::validate::flow_gate(&c.mesh));
    }
    report.passed = report.gates.iter().all(|g| g.passed);
    let mut warnings = kept_warnings(&kept, &c);
    warnings.extend(weak_passage_warnings(&c.passage_evidence));
    warnings.extend(uncertain_passage_warnings(&c.uncertain));
    warnings.extend(missing_vessel_warnings(&c.caps));
    let mesh_ml = c.mesh.structure_volumes_ml();
    let structures = Structure::ALL
        .iter()
        .filter(|s| c.voxel_ml[s.label() as usize] + c.cleaned_ml[s.label() as usize] > 0.0)
        .map(|s| {
            let l = s.label() as usize;
            ConformingEntry {
                structure: s.name(),
                mask_volume_ml: c.voxel_ml[l],
                removed_by_cleaning_ml: c.cleaned_ml[l],
                cut_by_caps_ml: c.caps.cut_ml[l],
                floating_islands_ml: c.islands.ml[l],
                mesh_volume_ml: mesh_ml[l],
                kept: kept.iter().find(|k| k.structure == *s).copied(),
                relative_difference: mesh_ml[l] / c.voxel_ml[l] - 1.0,
                tets: c
                    .mesh
                    .volume
                    .regions
                    .iter()
                    .filter(|&&r| r as usize == l)
                    .count(),
            }
        })
        .collect();
    let detail = ConformingDetail {
        options: opts.key_text(),
        lost: c.lost.iter().map(|s| s.name()).collect(),
        pinches_repaired: &c.pinches,
        slivers: &c.slivers,
        floating_islands: &c.islands,
        patches: conforming::patch_table(&c.mesh),
        passages: &c.passage_evidence,
        caps: &c.caps,
        cap_shapes: &c.cap_shapes,
        mesh_3: &c.log,
    };
    let made = Made {
        report,
        warnings,
        written,
        uncapped: c.caps.missing.clone(),
    };
    finish(map, req, place, "conforming", structures, detail, made)
}

/// The gate of what the mesh kept: no structure loses more than
/// [`LOST_SHARE_GATE`] of its voxels.
fn kept_gate(kept: &[Kept]) -> crate::volume::validate::Gate {
    let over: Vec<String> = kept
        .iter()
        .filter(|k| k.lost_share() > LOST_SHARE_GATE)
        .map(|k| {
            format!(
                "{} lost {:.1} %",
                k.structure.name(),
                100.0 * k.lost_share()
            )
        })
        .collect();
    crate::volume::validate::Gate {
        name: format!(
            "every structure keeps >= {:.0} % of its voxels",
            100.0 * (1.0 - LOST_SHARE_GATE)
        ),
        passed: over.is_empty(),
        detail: if over.is_empty() {
            "all kept".into()
        } else {
            over.join(", ")
        },
    }
}

/// A warning for each structure that dropped or fell short of its voxels
/// beyond the warning shares, with where the volume went.
fn kept_warnings(kept: &[Kept], c: &Conformed) -> Vec<String> {
    kept.iter()
        .filter(|k| k.warned())
        .map(|k| {
            let l = k.structure.label() as usize;
            format!(
                "{}: the mesh lacks {:.1} % of its {:.1} mL of voxels: {:.1} mL in parts apart from its \
                 largest component, {:.1} mL of floating islands dropped after meshing, and a \
                 {:.1} % shortfall of the meshed surface against the voxels kept",
                k.structure.name(),
                100.0 * k.lost_share(),
                c.voxel_ml[l] + c.cleaned_ml[l],
                c.cleaned_ml[l],
                c.islands.ml[l],
                100.0 * k.shortfall_share
            )
        })
        .collect()
}

/// A warning for each vessel a wall cap could give that has no cap.
fn missing_vessel_warnings(caps: &crate::volume::conforming::caps::CapReport) -> Vec<String> {
    caps.missing
        .iter()
        .map(|v| {
            format!(
                "{}: the map shows no free end of it, so the {} has no cap for it (a segmentation \
                 that stops the vessel at the chamber wall; it can be capped on the wall)",
                v.base_name(),
                v.structure().name()
            )
        })
        .collect()
}

/// A warning for each septal defect `diagnose` could not decide on: its
/// passage is closed.
fn uncertain_passage_warnings(uncertain: &[crate::base::anatomy::Defect]) -> Vec<String> {
    uncertain
        .iter()
        .map(|d| {
            let pair = if *d == crate::base::anatomy::Defect::ASD {
                "LA|RA"
            } else {
                "LV|RV"
            };
            format!(
                "diagnose cannot decide whether the map has an {d} (see its notes): the passage {pair} is \
                 closed in the fluid; list it among the passages to open it"
            )
        })
        .collect()
}

/// A warning for each passage opened on weak evidence.
fn weak_passage_warnings(
    evidence: &[crate::volume::conforming::domains::PassageEvidence],
) -> Vec<String> {
    evidence
        .iter()
        .filter(|e| !e.weak.is_empty())
        .map(|e| {
            format!(
                "the passage {} ({}) is open in the fluid on weak evidence: {}",
                e.passage,
                e.reading,
                e.weak.join("; ")
            )
        })
        .collect()
}

/// A warning per structure whose meshed surface has a larger genus than
/// its voxels ([`crate::labelmap::topology::genus`]): a handle the labels
/// do not have, where a wall or a gap thinner than the mesher's blur was
/// perforated or bridged (a wall without holes in the map, with one in the
/// mesh).
fn handle_warnings(
    map: &LabelMap,
    structures: &[crate::volume::validate::StructureReport],
) -> Vec<String> {
    structures
        .iter()
        .filter_map(|s| {
            let meshed = s.genus()?;
            let labelled = crate::labelmap::topology::genus(map, s.label);
            (meshed > labelled).then(|| {
                format!(
                    "{}: the mesh's surface has genus {meshed}, its voxels {labelled}: the mesher \
                     perforated a wall or bridged a gap thinner than its blur (a hole the labels do not have)",
                    s.name
                )
            })
        })
        .collect()
}

/// What a mesher made: the validation, the warnings and the files written.
struct Made {
    report: crate::volume::validate::ValidationReport,
    warnings: Vec<String>,
    written: Vec<std::path::PathBuf>,
    uncapped: Vec<crate::volume::conforming::caps::Vessel>,
}

/// Writes `report.json` beside the files made and says what was made,
/// with a warning for every surface with more handles than its labels.
fn finish<S: serde::Serialize, D: serde::Serialize>(
    map: &LabelMap,
    req: &SegmentationMeshing,
    place: &Place,
    engine: &'static str,
    structures: Vec<S>,
    detail: D,
    mut made: Made,
) -> Result<MeshedSegmentation> {
    made.warnings
        .extend(handle_warnings(map, &made.report.structures));
    let report = MeshReport {
        input: req.input.display().to_string(),
        labels: req.labels.to_string(),
        engine,
        missing: req.missing.iter().map(|s| s.name()).collect(),
        structures,
        detail,
        warnings: &made.warnings,
        validation: &made.report,
        files: made.written.iter().map(|p| place.name(p)).collect(),
        seconds: req.started.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_vec_pretty(&report)?;
    crate::base::fsutil::write_atomic(&place.dir.join("report.json"), &json)?;
    Ok(MeshedSegmentation {
        files: made.written.len() + 1,
        report: made.report,
        warnings: made.warnings,
        uncapped: made.uncapped,
    })
}

/// `report.json` of `chdmesh mesh`: what was read, the structures, what
/// the engine did (`detail`, flattened), the warnings, the validation and
/// the files written.
#[derive(serde::Serialize)]
struct MeshReport<'a, S, D> {
    input: String,
    labels: String,
    engine: &'static str,
    missing: Vec<&'static str>,
    structures: Vec<S>,
    #[serde(flatten)]
    detail: D,
    warnings: &'a [String],
    validation: &'a crate::volume::validate::ValidationReport,
    files: Vec<String>,
    seconds: f64,
}

/// A structure of the per-structure mesher's report.
#[derive(serde::Serialize)]
struct PerStructureEntry {
    structure: &'static str,
    mask_volume_ml: f64,
    cleaned_mask_ml: f64,
    surface_volume_ml: f64,
    kept: Option<Kept>,
    vertices: usize,
    faces: usize,
    tets: Option<usize>,
    timings: crate::volume::per_structure::StageTimes,
}

/// The per-structure mesher's options.
#[derive(serde::Serialize)]
struct PerStructureDetail {
    smooth_mm: f64,
    target_edge_mm: f64,
}

/// A structure of the conforming mesher's report (volumes in mL).
#[derive(serde::Serialize)]
struct ConformingEntry {
    structure: &'static str,
    mask_volume_ml: f64,
    removed_by_cleaning_ml: f64,
    cut_by_caps_ml: f64,
    floating_islands_ml: f64,
    mesh_volume_ml: f64,
    kept: Option<Kept>,
    relative_difference: f64,
    tets: usize,
}

/// What the conforming mesher did: its options, the structures lost, its
/// repairs, the patches and caps, Mesh_3's stages.
#[derive(serde::Serialize)]
struct ConformingDetail<'a> {
    options: String,
    lost: Vec<&'static str>,
    pinches_repaired: &'a crate::volume::conforming::PinchRepair,
    slivers: &'a crate::volume::conforming::SliverRemoval,
    floating_islands: &'a crate::volume::conforming::Islands,
    patches: Vec<crate::volume::conforming::PatchRow>,
    passages: &'a [crate::volume::conforming::domains::PassageEvidence],
    caps: &'a crate::volume::conforming::caps::CapReport,
    cap_shapes: &'a [crate::volume::conforming::caps::CapShape],
    mesh_3: &'a str,
}

/// A folder `mesh` may replace: empty, new, or an earlier `mesh` output
/// (its `report.json` lists every file in it).
pub fn own_mesh_dir(out: &Path) -> Result<()> {
    let listed: Vec<std::path::PathBuf> = std::fs::read(out.join("report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["files"].as_array().cloned())
        .map_or_else(Vec::new, |f| {
            f.iter()
                .filter_map(|x| x.as_str().map(std::path::PathBuf::from))
                .collect()
        });
    let known =
        |rel: &Path| rel == Path::new("report.json") || listed.iter().any(|f| f.ends_with(rel));
    crate::base::fsutil::refuse_unknown_files(out, &known, "chdmesh mesh")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed manifold surface report of `label` with `chi` = V - E + F
    /// over one component.
    fn surface(label: u8, chi: i64) -> crate::volume::validate::StructureReport {
        crate::volume::validate::StructureReport {
            label,
            name: "Myo".into(),
            vertices: 8,
            faces: 12,
            closed: true,
            edge_manifold: true,
            consistently_oriented: true,
            outward: true,
            euler_characteristic: chi,
            components: 1,
            volume_ml: 1.0,
            intersecting_pairs: 0,
            faces_involved: 0,
            tetrahedralization: None,
            errors: Vec::new(),
        }
    }

    /// A ring of voxels (genus 1) meshed as a sphere or a torus: no
    /// warning; a ball meshed as a torus: the warning names the structure
    /// and both genera.
    #[test]
    fn a_mesh_with_a_handle_its_voxels_lack_is_warned() {
        let myo = Structure::Myo.label();
        let mut ring = LabelMap::isotropic([12, 12, 5], 1.0, [0.0; 3]);
        let mut ball = ring.clone();
        for j in 2..10 {
            for i in 2..10 {
                let edge = !(4..8).contains(&i) || !(4..8).contains(&j);
                let v = ring.index(i, j, 2);
                ring.data[v] = if edge { myo } else { 0 };
                ball.data[v] = myo;
            }
        }
        assert!(handle_warnings(&ring, &[surface(myo, 2)]).is_empty());
        assert!(handle_warnings(&ring, &[surface(myo, 0)]).is_empty());
        let w = handle_warnings(&ball, &[surface(myo, 0)]);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with("Myo: the mesh's surface has genus 1, its voxels 0"),
            "{w:?}"
        );
    }
}
