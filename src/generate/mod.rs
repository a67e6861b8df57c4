//! The recipes that make a subject. From the model (`chdmesh generate`,
//! `interpolate`; this module): template stage ([`template`]) -> flow stage
//! ([`flow`]) -> validation -> writers, one subject at a time. From a
//! segmentation (`chdmesh mesh`): [`segmentation`].
//!
//! A subject of type T with code index i:
//! 1. T's template (cached per model, type and options): by default one
//!    conforming multi-domain volume whose structures share their
//!    interfaces, with named caps ([`crate::volume::conforming`]); or, on
//!    request, per structure a surface and a tet volume that starts with the
//!    surface's vertices.
//! 2. Every volume vertex is pushed through the forward flow of the code
//!    (from the atanh of its cube coordinates, as training evaluates the
//!    template). The subject keeps the template's tets, so every subject of
//!    T shares T's connectivity vertex for vertex. Tets the push inverted
//!    are repaired by moving interior vertices ([`crate::mesh::untangle`]).
//!    Each cap is first moved onto its plane (`cap_planes`, on by default),
//!    so a solver's inlet and outlet are flat, and the caps' planes are then
//!    fitted again where their facets are.
//!    (Per structure, `retetrahedralize` meshes each pushed surface afresh
//!    instead; surfaces still correspond, volumes do not.)
//! 3. Jacobians: for each pushed tet, the ratio of its signed volume to the
//!    template tet's; a tet is inverted when it is <= 0. The flow is not
//!    guaranteed to be a diffeomorphism after 5 Euler steps, so this is
//!    measured, not assumed; `reject_inverted` turns it into a gate.
//! 4. Validation ([`crate::volume::validate`]): 0 crossings anywhere in the
//!    patch complex, 0 inverted tets, closed manifold structure surfaces;
//!    quality reported.
//! 5. The surfaces are rasterised to a label map (image-segmentation pair,
//!    mm affine) and diagnosed by the topology checker; the record says
//!    whether that gives the requested type.
//! 6. Outputs go to `<out>/<subject>/` through a temporary folder renamed
//!    at the end, so a subject folder is either complete or absent:
//!    `volume.vtu`, `surfaces.vtp`, `<structure>.vtp`, `labels.nii.gz`,
//!    `info.json`, `record.json`, and the solver exports asked for
//!    ([`crate::export`]).

pub mod flow;
pub mod implicit;
pub mod segmentation;
pub mod template;

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::base::anatomy::{Diagnosis, LabelConvention};
use crate::base::error::{Error, Result};
use crate::base::fsutil::{write_dir_atomically, ExistingDir};
use crate::diagnose;
use crate::export::per_structure::write_outputs;
use crate::ffi::tetgen;
use crate::labelmap::{nifti, LabelMap};
use crate::mesh::io::OutputOptions;
use crate::mesh::quality::{self, QualityStats};
use crate::mesh::untangle::{self, UntangleReport};
use crate::mesh::{rasterize, TetMesh, TriMesh};
use crate::model::checkpoint::LoadedModel;
use crate::volume::conforming::caps::{self, CapFlattening, CapPlanes};
use crate::volume::conforming::domains::FluidRegion;
use crate::volume::conforming::ConformingMesh;
use crate::volume::per_structure::{StageTimes, StructureMesh};
use crate::volume::validate::{self, PairReport, ValidateOptions};

pub use flow::CodeSource;
pub use template::{type_template, TemplateOptions, TypeTemplate};

/// The raster spacings a subject's label map may have (mm): finer than a
/// quarter millimetre, a whole heart's grid nears a gigavoxel; coarser than
/// 10 mm it no longer resolves the heart's walls.
pub const RASTER_SPACING_MM: (f64, f64) = (0.25, 10.0);

/// The most subjects one `generate`, `sample` or sweep may ask for.
pub const MAX_SUBJECTS: usize = 1_000_000;

/// Refuses a raster spacing outside [`RASTER_SPACING_MM`] (`what` names the
/// option or config key).
pub fn check_raster_spacing(mm: f64, what: &str) -> Result<()> {
    let (lo, hi) = RASTER_SPACING_MM;
    if !(mm.is_finite() && (lo..=hi).contains(&mm)) {
        return Err(Error::Invalid(format!(
            "{what} must be {lo} to {hi} mm (got {mm})"
        )));
    }
    Ok(())
}

/// Refuses a subject count of 0 or over [`MAX_SUBJECTS`] (`what` names it).
pub fn check_subject_count(n: Option<usize>, what: &str) -> Result<()> {
    match n {
        Some(n) if (1..=MAX_SUBJECTS).contains(&n) => Ok(()),
        _ => Err(Error::Invalid(format!(
            "{what} must be 1 to {MAX_SUBJECTS} subjects in all (split larger runs)"
        ))),
    }
}

/// Everything `generate` needs besides the model and the template.
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    pub code: CodeSource,
    pub seed: u64,
    /// Voxel size of the rasterised label map (mm).
    pub raster_spacing_mm: f64,
    pub outputs: OutputOptions,
    /// Fail a subject whose pushed volume has an inverted tet.
    pub reject_inverted: bool,
    /// TetGen on every pushed surface instead of pushing the template's tets.
    pub retetrahedralize: bool,
    /// A conforming volume's caps made planes after the push, or left as pushed.
    pub cap_planes: CapPlanes,
    pub validate: ValidateOptions,
    /// Also write a synthetic image of the rasterised label map
    /// (`image.nii.gz`, seeded by the run's seed and the subject's name).
    pub image: Option<crate::synth::ImageMode>,
    /// Copied into every record: a key of everything that decides a
    /// subject's files, so a resumed sweep can tell a finished subject of
    /// the same settings from a stale one (empty outside sweeps).
    pub run_key: String,
    /// The fitted map's frame a subject is written in (its mesh moved by
    /// the inverse of the fit's placement, its label map on the map's
    /// grid), from [`CodeSource::placement`]; `None`: the model's frame.
    pub placement: Option<crate::model::fit::PlacementRecord>,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        GenerateOptions {
            code: CodeSource::TrainingStats { sigma: 1.0 },
            seed: 0,
            raster_spacing_mm: 1.25,
            outputs: OutputOptions::default(),
            reject_inverted: false,
            retetrahedralize: false,
            cap_planes: CapPlanes::Flat,
            validate: ValidateOptions::default(),
            image: None,
            run_key: String::new(),
            placement: None,
        }
    }
}

/// Jacobian determinants of the pushed tets relative to the template's.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JacobianReport {
    pub tets: usize,
    /// Tets whose determinant is <= 0.
    pub inverted: usize,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub min: f64,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub mean: f64,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub max: f64,
}

/// Determinant of the piecewise-linear map `template -> pushed` on every tet
/// (signed volume ratio), summarised.
pub fn jacobian_report(template: &TetMesh, pushed: &[[f64; 3]]) -> JacobianReport {
    let (mut min, mut max, mut sum, mut inverted) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0);
    for t in &template.tets {
        let v0 = quality::tet_quality(t.map(|k| template.vertices[k as usize])).signed_volume;
        let v1 = quality::tet_quality(t.map(|k| pushed[k as usize])).signed_volume;
        let j = v1 / v0;
        min = min.min(j);
        max = max.max(j);
        sum += j;
        // NaN (a degenerate template tet) counts as inverted.
        let positive = j > 0.0;
        inverted += usize::from(!positive);
    }
    let n = template.tets.len();
    JacobianReport {
        tets: n,
        inverted,
        min,
        mean: if n > 0 { sum / n as f64 } else { f64::NAN },
        max,
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StructureRecord {
    pub name: String,
    pub vertices: usize,
    pub faces: usize,
    pub tets: usize,
    pub intersecting_pairs: usize,
    /// Faces of this structure in at least one intersecting pair within it
    /// (records older than this field: unknown, read as none).
    #[serde(default)]
    pub intersected_faces: usize,
    pub closed_manifold: bool,
    /// The surface's genus ([`validate::StructureReport::genus`]): 0 for a
    /// wall without holes; absent for records older than this field or a
    /// surface that is not a closed manifold.
    #[serde(default)]
    pub genus: Option<u32>,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub volume_ml: f64,
    pub jacobian: Option<JacobianReport>,
    pub quality: Option<QualityStats>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SubjectTimes {
    /// The push through the flow (untangling excluded).
    pub flow_s: f64,
    /// Repairing the tets the push inverted (conforming volumes).
    #[serde(default)]
    pub untangle_s: f64,
    pub validate_s: f64,
    pub rasterize_s: f64,
    pub diagnose_s: f64,
    /// Making the synthetic image (0 without one).
    #[serde(default)]
    pub image_s: f64,
    pub write_s: f64,
    pub total_s: f64,
}

/// A pushed conforming volume: its untangling (interior vertices moved,
/// patch vertices kept) and the cells' quality before and after.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VolumeRecord {
    /// Interior vertices moved, patch vertices kept.
    pub untangle: UntangleReport,
    /// Where that left tets inverted: the second pass, which also moved
    /// the patch vertices of those tets (off their patch by `max_move_mm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub untangle_released: Option<UntangleReport>,
    pub quality_before: QualityStats,
    pub quality_after: QualityStats,
    /// Jacobian of the whole push (template -> untangled subject).
    pub jacobian: JacobianReport,
    /// Faces of the patch complex that cross (0 is a gate).
    pub complex_crossings: usize,
    /// The caps as written: their area and how far each is from a plane.
    #[serde(default)]
    pub caps: Vec<crate::volume::conforming::caps::CapShape>,
    /// How far each cap was from its plane after the push, before it was
    /// flattened (in the model's frame; absent with caps left as pushed).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cap_flattening: Vec<CapFlattening>,
    /// Interior vertices near the flattened caps moved to give the cells
    /// there back their shape (absent with caps left as pushed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cap_relax: Option<CapRelax>,
}

/// The per-subject JSON record (`record.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SubjectRecord {
    pub subject: String,
    #[serde(with = "crate::base::anatomy::diagnosis_text")]
    pub requested: Diagnosis,
    pub diagnosis_vector: [f32; 6],
    pub model_fingerprint: String,
    pub code_source: String,
    pub seed: u64,
    pub index: usize,
    pub structures: Vec<StructureRecord>,
    pub between: Vec<PairReport>,
    /// Pushed tets with a non-positive Jacobian, all structures.
    pub inverted_tets: usize,
    /// The diagnosis the topology checker gives the rasterised label map.
    #[serde(with = "crate::base::anatomy::diagnosis_text")]
    pub diagnosed: Diagnosis,
    pub diagnosis_matches: bool,
    pub passed: bool,
    pub failures: Vec<String>,
    #[serde(default)]
    pub timings: SubjectTimes,
    pub files: Vec<String>,
    /// [`GenerateOptions::run_key`].
    #[serde(default)]
    pub run_key: String,
    /// The untangling of a pushed conforming mesh (absent for per-structure
    /// volumes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub volume: Option<VolumeRecord>,
    /// What was drawn for `image.nii.gz` (absent without an image).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<crate::synth::Appearance>,
    /// The fit's placement whose inverse put the subject in the fitted
    /// map's frame (absent: the model's frame). `volume`'s quality and
    /// Jacobians describe the push, in the model's frame; the structures'
    /// volumes are those of the files written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placement: Option<crate::model::fit::PlacementRecord>,
    /// The fluid's regions and their caps, when the exports are for a
    /// flow solver (the flow gate: [`validate::flow_gate_of`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fluid_regions: Option<Vec<FluidRegion>>,
}

/// A file-system friendly name of a diagnosis: `VSD+ToF` -> `VSD_ToF`.
pub fn type_slug(d: &Diagnosis) -> String {
    d.to_string().replace('+', "_").replace('=', "-")
}

/// The subject folder name of code `index` of type `d`.
pub fn subject_name(d: &Diagnosis, index: usize) -> String {
    format!("{}_{index:04}", type_slug(d))
}

/// One generated anatomy in memory.
pub struct Anatomy {
    pub structures: Vec<StructureMesh>,
    pub jacobians: Vec<Option<JacobianReport>>,
    /// The pushed and untangled conforming mesh, when the template has one.
    pub conforming: Option<PushedConforming>,
}

impl Anatomy {
    /// Moves every vertex by `to`, a similarity of positive scale (so
    /// orientation, correspondence and every validation's outcome hold),
    /// and refits the caps' planes to their moved facets. The push's
    /// records (untangling, quality, Jacobians) stay those of the push.
    pub fn move_by(&mut self, to: impl Fn([f64; 3]) -> [f64; 3] + Sync) {
        use rayon::prelude::*;
        let moved = |v: &mut Vec<[f64; 3]>| v.par_iter_mut().for_each(|p| *p = to(*p));
        for s in &mut self.structures {
            moved(&mut s.surface.vertices);
            if let Some(v) = &mut s.volume {
                moved(&mut v.vertices);
            }
        }
        if let Some(c) = &mut self.conforming {
            let mut vertices = c.mesh.volume.vertices.clone();
            moved(&mut vertices);
            c.mesh = c.mesh.with_vertices(vertices);
            c.mesh.caps = caps::refit(&c.mesh);
        }
    }
}

/// A conforming template pushed through the flow and untangled.
pub struct PushedConforming {
    pub mesh: ConformingMesh,
    pub untangle: UntangleReport,
    /// The second pass, with patch vertices of the tets still inverted
    /// freed ([`untangle_pushed`]); `None` when the first pass sufficed.
    pub untangle_released: Option<UntangleReport>,
    pub untangle_s: f64,
    /// The caps moved onto their planes before the untangling (empty with
    /// [`CapPlanes::AsPushed`]).
    pub cap_flattening: Vec<CapFlattening>,
    /// The cells around the flattened caps and walls relaxed towards their
    /// template shape ([`untangle::relax_around`]).
    pub cap_relax: Option<CapRelax>,
    pub quality_before: QualityStats,
    pub jacobian: JacobianReport,
}

/// Repairs the tets a push inverted: first by moving interior vertices
/// only; where that cannot do it (a tet whose four corners all lie on
/// patches), a second pass also frees the corners of the tets still
/// inverted, which then leave their patch by the second report's
/// `max_move_mm` (the mesh stays conforming: the vertices stay shared),
/// except the vertices of flattened caps, which stay on their planes.
fn untangle_pushed(
    rest: &[[f64; 3]],
    pushed: &mut [[f64; 3]],
    mesh: &ConformingMesh,
    on_flat_cap: &[bool],
) -> (UntangleReport, Option<UntangleReport>) {
    let tets = &mesh.volume.tets;
    let opts = untangle::UntangleOptions::default();
    let mut locked = mesh.on_patches();
    let first = untangle::untangle(rest, pushed, tets, &locked, &opts);
    if first.inverted_after == 0 {
        return (first, None);
    }
    for t in tets {
        let p = t.map(|v| pushed[v as usize]);
        if untangle::signed_volume(p) <= 0.0 {
            t.iter()
                .filter(|&&v| !on_flat_cap.get(v as usize).copied().unwrap_or(false))
                .for_each(|&v| locked[v as usize] = false);
        }
    }
    let second = untangle::untangle(rest, pushed, tets, &locked, &opts);
    (first, Some(second))
}

/// Relaxes the cells around flattened caps ([`untangle::relax_around`]):
/// first moving interior vertices only; then, for cells still squeezed
/// ([`caps::squeezed_corners`]), also their corners off the caps, which may
/// leave their surface (by the report's `max_move_mm`).
fn relax_flattened(
    rest: &[[f64; 3]],
    pushed: &mut [[f64; 3]],
    mesh: &ConformingMesh,
    flat: &caps::Flattened,
) -> CapRelax {
    let opts = untangle::UntangleOptions::default();
    let tets = &mesh.volume.tets;
    let mut locked = mesh.on_patches();
    let interior = untangle::relax_around(rest, pushed, tets, &locked, &flat.moved, &opts);
    let squeezed = caps::squeezed_corners(tets, &flat.on_cap, &flat.as_pushed, pushed);
    let released = squeezed.iter().any(|&x| x).then(|| {
        locked
            .iter_mut()
            .zip(&squeezed)
            .for_each(|(l, &s)| *l &= !s);
        untangle::relax_around(rest, pushed, tets, &locked, &squeezed, &opts)
    });
    CapRelax { interior, released }
}

/// The relaxation around flattened caps ([`relax_flattened`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CapRelax {
    /// Interior vertices moved.
    pub interior: UntangleReport,
    /// Where cells were still squeezed: their corners off the caps freed too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub released: Option<UntangleReport>,
}

/// Pushes a conforming template: every vertex through the flow; with
/// [`CapPlanes::Flat`] each cap moved onto its plane
/// ([`caps::flatten_onto_planes`]); then the tets that this inverted
/// repaired by moving interior vertices only (patch vertices keep their
/// positions, so the surfaces and their correspondence are the flow's);
/// the caps' planes are fitted again to where their facets now are
/// ([`caps::refit`]).
fn push_conforming(
    model: &LoadedModel,
    template: &TypeTemplate,
    mesh: &ConformingMesh,
    code: &tch::Tensor,
    cap_planes: CapPlanes,
) -> Result<Anatomy> {
    let rest = &mesh.volume.vertices;
    // The solid's base is decided on the template, so every subject of the
    // type has the same base facets.
    mesh.base();
    let mut pushed = flow::push_points(&model.model, &model.config.mapping, code, rest)?;
    let quality_before = quality::quality_stats(&pushed, &mesh.volume.tets);
    let clock = Instant::now();
    let flat = match cap_planes {
        CapPlanes::Flat => Some(caps::flatten_onto_planes(mesh, &mut pushed)),
        CapPlanes::AsPushed => None,
    };
    let on_flat_cap = flat.as_ref().map_or(&[][..], |f| &f.on_cap[..]);
    let (untangle, untangle_released) = untangle_pushed(rest, &mut pushed, mesh, on_flat_cap);
    let cap_relax = flat
        .as_ref()
        .map(|f| relax_flattened(rest, &mut pushed, mesh, f));
    let cap_flattening = flat.map(|f| f.caps).unwrap_or_default();
    let untangle_s = clock.elapsed().as_secs_f64();
    let jacobian = jacobian_report(&mesh.volume, &pushed);
    let mut mesh = mesh.with_vertices(pushed);
    mesh.caps = caps::refit(&mesh);
    let structures = template
        .structures
        .iter()
        .map(|s| StructureMesh {
            structure: s.structure,
            surface: mesh.structure_surface(s.structure),
            volume: Some(mesh.structure_volume(s.structure)),
            mask_volume_ml: 0.0,
            cleaned_mask_ml: 0.0,
            timings: StageTimes::default(),
        })
        .collect::<Vec<_>>();
    Ok(Anatomy {
        jacobians: vec![None; structures.len()],
        structures,
        conforming: Some(PushedConforming {
            mesh,
            untangle,
            untangle_released,
            untangle_s,
            cap_flattening,
            cap_relax,
            quality_before,
            jacobian,
        }),
    })
}

/// How a template is pushed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PushOptions {
    /// TetGen on every pushed surface instead of pushing the template's
    /// tets (per-structure templates).
    pub retetrahedralize: bool,
    /// Whether a conforming mesh's caps are made planes after the push.
    pub cap_planes: CapPlanes,
}

/// Pushes a template through the flow of `code` (steps 2-3 of the module docs).
pub fn push_template(
    model: &LoadedModel,
    template: &TypeTemplate,
    code: &tch::Tensor,
    opts: &PushOptions,
) -> Result<Anatomy> {
    let retetrahedralize = opts.retetrahedralize;
    if let Some(mesh) = &template.conforming {
        if retetrahedralize {
            return Err(Error::Invalid(
                "`retetrahedralize` applies to per-structure templates (the conforming mesh is pushed whole)".into(),
            ));
        }
        return push_conforming(model, template, mesh, code, opts.cap_planes);
    }
    let mut all = Vec::new();
    let mut offsets = Vec::new();
    for s in &template.structures {
        let v = s
            .volume
            .as_ref()
            .ok_or_else(|| Error::Invalid("the template has no volume mesh".into()))?;
        offsets.push(all.len());
        all.extend_from_slice(&v.vertices);
    }
    let pushed = flow::push_points(&model.model, &model.config.mapping, code, &all)?;
    let mut structures = Vec::new();
    let mut jacobians = Vec::new();
    for (s, &o) in template.structures.iter().zip(&offsets) {
        let tv = s.volume.as_ref().expect("checked above");
        let moved = &pushed[o..o + tv.vertices.len()];
        let surface = TriMesh {
            vertices: moved[..s.surface.vertices.len()].to_vec(),
            triangles: s.surface.triangles.clone(),
            labels: s.surface.labels.clone(),
        };
        let (volume, jac) = if retetrahedralize {
            let t =
                tetgen::tetrahedralize(&surface.vertices, &surface.triangles, &Default::default())
                    .map_err(|e| Error::Invalid(format!("{}: {e}", s.structure.name())))?;
            let n = t.tets.len();
            (
                TetMesh {
                    vertices: t.vertices,
                    tets: t.tets,
                    regions: vec![s.structure.label(); n],
                },
                None,
            )
        } else {
            let jac = jacobian_report(tv, moved);
            (
                TetMesh {
                    vertices: moved.to_vec(),
                    tets: tv.tets.clone(),
                    regions: tv.regions.clone(),
                },
                Some(jac),
            )
        };
        structures.push(StructureMesh {
            structure: s.structure,
            surface,
            volume: Some(volume),
            mask_volume_ml: 0.0,
            cleaned_mask_ml: 0.0,
            timings: StageTimes::default(),
        });
        jacobians.push(jac);
    }
    Ok(Anatomy {
        structures,
        jacobians,
        conforming: None,
    })
}

/// The label map of an anatomy (step 5): its surfaces rasterised on an
/// isotropic grid around them.
pub fn anatomy_label_map(structures: &[StructureMesh], spacing_mm: f64) -> Result<LabelMap> {
    let merged = TriMesh::merge(
        &structures
            .iter()
            .map(|s| s.surface.clone())
            .collect::<Vec<_>>(),
    );
    let (dims, affine) = rasterize::grid_around(&merged, spacing_mm, 3.0 * spacing_mm)?;
    rasterize(&merged, dims, affine)
}

/// The structures rasterised on a given grid (a fitted map's), its size
/// checked before anything is allocated.
pub fn label_map_on_grid(
    structures: &[StructureMesh],
    dims: [usize; 3],
    affine: nalgebra::Matrix4<f64>,
) -> Result<LabelMap> {
    crate::labelmap::check_grid(dims, "the fitted map's grid", "placement.json")?;
    let merged = TriMesh::merge(
        &structures
            .iter()
            .map(|s| s.surface.clone())
            .collect::<Vec<_>>(),
    );
    rasterize(&merged, dims, affine)
}

/// Generates, validates and writes one subject (see the module docs).
pub fn generate_subject(
    model: &LoadedModel,
    template: &TypeTemplate,
    opts: &GenerateOptions,
    index: usize,
    out: &Path,
) -> Result<SubjectRecord> {
    let code = flow::shape_code(model, &opts.code, opts.seed, index)?;
    let subject = Subject {
        template,
        code: &code,
        index,
        name: &subject_name(&template.diagnosis, index),
    };
    generate_subject_with_code(model, opts, &subject, out)
}

/// One subject to generate: a template, the shape code `[1, C, R, R, R]`
/// that pushes it, the index recorded and the folder name.
pub struct Subject<'a> {
    pub template: &'a TypeTemplate,
    pub code: &'a tch::Tensor,
    pub index: usize,
    pub name: &'a str,
}

/// The subject's anatomy: its template pushed by its code, in the fitted
/// map's frame when the options have a placement.
fn pushed_subject(
    model: &LoadedModel,
    subject: &Subject,
    opts: &GenerateOptions,
) -> Result<Anatomy> {
    let push = PushOptions {
        retetrahedralize: opts.retetrahedralize,
        cap_planes: opts.cap_planes,
    };
    let mut anatomy = push_template(model, subject.template, subject.code, &push)?;
    if let Some(p) = &opts.placement {
        anatomy.move_by(|x| p.to_map(x));
    }
    Ok(anatomy)
}

/// The subject's rasterised label map: on the fitted map's grid when the
/// options have a placement, else on a grid of `raster_spacing_mm` around it.
fn subject_label_map(anatomy: &Anatomy, opts: &GenerateOptions) -> Result<LabelMap> {
    match &opts.placement {
        Some(p) => label_map_on_grid(&anatomy.structures, p.map_dims, p.map_affine_matrix()),
        None => anatomy_label_map(&anatomy.structures, opts.raster_spacing_mm),
    }
}

/// [`generate_subject`] with a given shape code, written to
/// `<out>/<subject.name>/`.
pub fn generate_subject_with_code(
    model: &LoadedModel,
    opts: &GenerateOptions,
    subject: &Subject,
    out: &Path,
) -> Result<SubjectRecord> {
    let clock = Instant::now();
    let mut times = SubjectTimes::default();
    let name = subject.name.to_string();
    // Refused before the work, not only when the new folder is placed.
    own_subject_dir(&out.join(&name))?;
    let template = subject.template;
    let anatomy = pushed_subject(model, subject, opts)?;
    times.untangle_s = anatomy.conforming.as_ref().map_or(0.0, |c| c.untangle_s);
    times.flow_s = clock.elapsed().as_secs_f64() - times.untangle_s;

    let t = Instant::now();
    let report = validate_anatomy(&name, &anatomy, &opts.validate)?;
    let fluid_regions = cfd_regions(&anatomy, &opts.outputs);
    times.validate_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let map = subject_label_map(&anatomy, opts)?;
    times.rasterize_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let topo = diagnose::analyse(&map, diagnose::DEFAULT_MIN_CONTACT_MM2);
    times.diagnose_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let image = subject_image(&map, opts, &name)?;
    times.image_s = t.elapsed().as_secs_f64();
    let diagnosis_matches = template.diagnosis.is_binary() && topo.is(&template.diagnosis);

    let Judged {
        failures,
        structures,
        inverted,
        volume,
    } = judge(&anatomy, &report, fluid_regions.as_deref(), opts);
    let mut record = SubjectRecord {
        subject: name.clone(),
        requested: template.diagnosis,
        diagnosis_vector: template.diagnosis.vector(),
        model_fingerprint: model.fingerprint.clone(),
        code_source: opts.code.describe(),
        seed: opts.seed,
        index: subject.index,
        structures,
        between: report.between.clone(),
        inverted_tets: inverted,
        diagnosed: topo.diagnosis,
        diagnosis_matches,
        passed: failures.is_empty(),
        failures,
        timings: times,
        files: Vec::new(),
        run_key: opts.run_key.clone(),
        volume,
        image: image.as_ref().map(|i| i.appearance.clone()),
        placement: opts.placement,
        fluid_regions,
    };
    let written = Written {
        anatomy: &anatomy,
        map: &map,
        image: image.as_ref(),
    };
    write_subject(
        &out.join(&name),
        &written,
        &opts.outputs,
        &mut record,
        clock,
    )?;
    Ok(record)
}

/// The fluid's regions of a conforming subject whose exports are for a
/// flow solver (the flow gate's input), else None.
fn cfd_regions(anatomy: &Anatomy, outputs: &OutputOptions) -> Option<Vec<FluidRegion>> {
    let c = anatomy.conforming.as_ref().filter(|_| outputs.for_cfd())?;
    Some(crate::volume::conforming::domains::fluid_regions(&c.mesh))
}

/// A validated subject's verdict: the gates it fails, its structures'
/// records, its inverted tets and its volume's record.
struct Judged {
    failures: Vec<String>,
    structures: Vec<StructureRecord>,
    inverted: usize,
    volume: Option<VolumeRecord>,
}

fn judge(
    anatomy: &Anatomy,
    report: &validate::ValidationReport,
    fluid_regions: Option<&[FluidRegion]>,
    opts: &GenerateOptions,
) -> Judged {
    let mut failures = gate_failures(report);
    failures.extend(fluid_regions.and_then(validate::flow_gate_failure));
    let (structures, mut inverted) = structure_records(anatomy, report);
    let volume = anatomy
        .conforming
        .as_ref()
        .map(|c| volume_record(c, report));
    if let Some(v) = &volume {
        inverted = v.quality_after.non_positive_volumes;
    }
    if opts.reject_inverted && inverted > 0 {
        failures.push(format!("{inverted} inverted tets (`reject_inverted`)"));
    }
    Judged {
        failures,
        structures,
        inverted,
        volume,
    }
}

/// "gate: detail" of every gate the report fails.
fn gate_failures(report: &validate::ValidationReport) -> Vec<String> {
    report
        .gates
        .iter()
        .filter(|g| !g.passed)
        .map(|g| format!("{}: {}", g.name, g.detail))
        .collect()
}

/// The synthetic image of a subject's label map, when asked for: seeded by
/// the run's seed and the subject's name.
fn subject_image(
    map: &LabelMap,
    opts: &GenerateOptions,
    name: &str,
) -> Result<Option<crate::synth::SynthImage>> {
    opts.image
        .map(|mode| {
            let o = crate::synth::SynthOptions {
                mode,
                seed: opts.seed,
                ..crate::synth::SynthOptions::default()
            };
            crate::synth::synthesize(map, &o, name)
        })
        .transpose()
}

/// A conforming anatomy validated as one complex; separate structures by
/// their merged surfaces.
fn validate_anatomy(
    name: &str,
    anatomy: &Anatomy,
    opts: &ValidateOptions,
) -> Result<validate::ValidationReport> {
    if let Some(c) = &anatomy.conforming {
        return validate::validate_conforming(name, &c.mesh, opts);
    }
    let surfaces: Vec<TriMesh> = anatomy
        .structures
        .iter()
        .map(|s| s.surface.clone())
        .collect();
    validate::validate_surface(name, &TriMesh::merge(&surfaces), opts)
}

fn volume_record(c: &PushedConforming, report: &validate::ValidationReport) -> VolumeRecord {
    let v = report.conforming.as_ref().expect("validated as conforming");
    VolumeRecord {
        untangle: c.untangle.clone(),
        untangle_released: c.untangle_released.clone(),
        quality_before: c.quality_before.clone(),
        quality_after: v.quality.clone(),
        jacobian: c.jacobian.clone(),
        complex_crossings: v.complex_crossings,
        caps: caps::planarity(&c.mesh),
        cap_flattening: c.cap_flattening.clone(),
        cap_relax: c.cap_relax.clone(),
    }
}

/// The per-structure records of an anatomy and its pushed tets with a
/// non-positive Jacobian (all structures).
fn structure_records(
    anatomy: &Anatomy,
    report: &validate::ValidationReport,
) -> (Vec<StructureRecord>, usize) {
    let mut structures = Vec::new();
    let mut inverted = 0;
    for ((s, jac), sr) in anatomy
        .structures
        .iter()
        .zip(&anatomy.jacobians)
        .zip(&report.structures)
    {
        let v = s.volume.as_ref().expect("pushed volumes exist");
        if let Some(j) = jac {
            inverted += j.inverted;
        }
        structures.push(StructureRecord {
            name: s.structure.name().to_string(),
            vertices: s.surface.vertices.len(),
            faces: s.surface.triangles.len(),
            tets: v.tets.len(),
            intersecting_pairs: sr.intersecting_pairs,
            intersected_faces: sr.faces_involved,
            closed_manifold: sr.closed && sr.edge_manifold && sr.consistently_oriented,
            genus: sr.genus(),
            volume_ml: sr.volume_ml,
            jacobian: jac.clone(),
            quality: Some(quality::quality_stats(&v.vertices, &v.tets)),
        });
    }
    (structures, inverted)
}

/// An existing subject folder may be replaced only when it is one this
/// tool wrote: a `record.json` that lists every file in it.
pub fn own_subject_dir(dir: &Path) -> Result<()> {
    let listed: Vec<String> = std::fs::read(dir.join("record.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<SubjectRecord>(&b).ok())
        .map_or_else(Vec::new, |r| r.files);
    let known = |rel: &Path| listed.iter().any(|f| Path::new(f) == rel);
    crate::base::fsutil::refuse_unknown_files(dir, &known, "chdmesh generate")
}

/// What a subject's folder is written from.
struct Written<'a> {
    anatomy: &'a Anatomy,
    map: &'a LabelMap,
    image: Option<&'a crate::synth::SynthImage>,
}

/// Writes a subject's files into `final_dir` (written whole, so the folder
/// is complete or absent), completing `record`
/// with the file list and the write and total times.
fn write_subject(
    final_dir: &Path,
    subject: &Written,
    outputs: &OutputOptions,
    record: &mut SubjectRecord,
    clock: Instant,
) -> Result<()> {
    let t = Instant::now();
    let check: crate::base::fsutil::DirCheck = &own_subject_dir;
    write_dir_atomically(
        final_dir,
        ExistingDir::Replace { check: Some(check) },
        |tmp| {
            let written = match &subject.anatomy.conforming {
                Some(c) => {
                    let provenance = crate::export::Provenance::Generated {
                        subject: record.subject.clone(),
                        model_fingerprint: record.model_fingerprint.clone(),
                        diagnosis: record.requested.to_string(),
                        code_source: record.code_source.clone(),
                        seed: record.seed,
                    };
                    crate::export::write_conforming(tmp, &c.mesh, outputs, &provenance)?
                }
                None => write_outputs(tmp, &subject.anatomy.structures, outputs)?,
            };
            nifti::write_label_map(
                &tmp.join("labels.nii.gz"),
                subject.map,
                LabelConvention::ImageChd,
            )?;
            record.files = written
                .iter()
                .filter_map(|p| p.strip_prefix(tmp).ok())
                .map(|p| p.display().to_string())
                .collect();
            record.files.push("labels.nii.gz".into());
            if let Some(image) = subject.image {
                image.write(&tmp.join("image.nii.gz"))?;
                record.files.push("image.nii.gz".into());
            }
            record.files.push("record.json".into());
            record.timings.write_s = t.elapsed().as_secs_f64();
            record.timings.total_s = clock.elapsed().as_secs_f64();
            let json = serde_json::to_string_pretty(record).expect("serialisable");
            crate::base::fsutil::write_atomic(&tmp.join("record.json"), json.as_bytes())
        },
    )
}

/// Summary line of a record, for the terminal.
pub fn record_line(r: &SubjectRecord) -> String {
    let within: usize = r.structures.iter().map(|s| s.intersecting_pairs).sum();
    format!(
        "{}: {} | intersecting pairs within structures {} | inverted tets {} | diagnosed {}{} | {:.1} s",
        r.subject,
        if r.passed { "pass" } else { "FAIL" },
        within,
        r.inverted_tets,
        r.diagnosed,
        if r.diagnosis_matches { " (matches)" } else { "" },
        r.timings.total_s
    )
}
