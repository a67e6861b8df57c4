//! The template stage: a type's zero-level sets, meshed once per model and
//! diagnosis and cached.
//!
//! 1. The type decoder is evaluated coarse to fine over the model's cube
//!    ([`type_template_refined`]) and turned into a label map (argmax
//!    channel, background below 0.5), so structures never overlap.
//! 2. Each structure is meshed by [`mesh_label_map`]: largest component,
//!    enclosed cavities filled, marching tetrahedra, CGAL isotropic
//!    remeshing to the target edge, a self-intersection check, and a TetGen
//!    tetrahedralisation that keeps the surface (its first vertices are the
//!    surface's, in order), which is what gives a whole cohort one surface
//!    and one tet connectivity per type.
//! 3. The result is cached under `<cache>/<key>/` with the key a SHA-256 of
//!    the model's fingerprint, the diagnosis vector and every option, so a
//!    cohort meshes each type once and a changed model or option never
//!    reads a stale template.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::base::anatomy::{CubeMapping, Diagnosis, LabelConvention, Structure};
use crate::base::error::{Error, Result};
use crate::base::fsutil::{write_dir_atomically, ExistingDir};
use crate::labelmap::{nifti, LabelMap};
use crate::mesh::io;
use crate::mesh::{TetMesh, TriMesh};
use crate::model::checkpoint::LoadedModel;
use crate::model::template::type_template_refined;
use crate::volume::conforming::{ConformingMesh, ConformingOptions};
use crate::volume::per_structure::{mesh_label_map, MeshingOptions, StageTimes, StructureMesh};

/// Bumped whenever what the cache holds, or how it is made, changes.
const TEMPLATE_CACHE_VERSION: u32 = 10;

#[derive(Clone, Debug)]
pub struct TemplateOptions {
    /// Voxels per axis of the first, fully evaluated grid.
    pub coarse: usize,
    /// Refinements by 2 near the level sets (32 and 2 give 128^3).
    pub levels: usize,
    /// Surface remeshing and tetrahedralisation (per-structure volumes).
    pub meshing: MeshingOptions,
    /// The conforming mesher's options; `None`: per-structure volumes.
    pub conforming: Option<ConformingOptions>,
}

impl Default for TemplateOptions {
    fn default() -> Self {
        TemplateOptions {
            coarse: 32,
            levels: 2,
            meshing: MeshingOptions {
                target_edge_mm: 2.0,
                ..MeshingOptions::default()
            },
            conforming: crate::volume::conforming::VolumeKind::default().template_options(2.0),
        }
    }
}

/// The template stage's grids: the coarse grid per axis, and how many times
/// it is refined by 2 near the level sets.
pub const TEMPLATE_COARSE: (usize, usize) = (4, 256);
pub const TEMPLATE_MAX_LEVELS: usize = 3;

impl TemplateOptions {
    /// The one check of the template stage's options (the edge has
    /// `mesh`'s range), for the CLI and sweep configs alike.
    pub fn check(&self) -> Result<()> {
        let (lo, hi) = TEMPLATE_COARSE;
        Error::check_range(
            "coarse",
            self.coarse as f64,
            (lo as f64, hi as f64),
            "voxels",
        )?;
        Error::check_range(
            "levels",
            self.levels as f64,
            (0.0, TEMPLATE_MAX_LEVELS as f64),
            "refinements",
        )?;
        let edge = match &self.conforming {
            Some(c) => c.edge_mm,
            None => self.meshing.target_edge_mm,
        };
        Error::check_range(
            "target_edge_mm",
            edge,
            crate::volume::per_structure::MESH_EDGE_MM,
            "mm",
        )
    }

    /// Everything that changes the result, as one line (part of the cache key).
    pub fn key_text(&self) -> String {
        let m = &self.meshing;
        if let Some(c) = &self.conforming {
            return format!(
                "coarse={} levels={} conforming={}",
                self.coarse,
                self.levels,
                c.key_text()
            );
        }
        format!(
            "coarse={} levels={} smooth={} taubin={} edge={} remesh_it={} tet={} tetopts={:?}",
            self.coarse,
            self.levels,
            m.smooth_mm,
            m.taubin_iterations,
            m.target_edge_mm,
            m.remesh_iterations,
            m.tetrahedralize,
            m.tet_options
        )
    }
}

/// The template cache used when none is named: `$XDG_CACHE_HOME/chdmesh/templates`,
/// else `~/.cache/chdmesh/templates`, else under the system's temp folder.
pub fn default_cache_root() -> std::path::PathBuf {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("chdmesh").join("templates")
}

/// One type's meshes: per structure the surface and the volume whose first
/// `surface.vertices.len()` vertices are the surface's.
#[derive(Clone, Debug)]
pub struct TypeTemplate {
    pub diagnosis: Diagnosis,
    /// The refined label map the meshes came from (model cube, mm).
    pub label_map: LabelMap,
    pub structures: Vec<StructureMesh>,
    /// The conforming mesh (when built with one): `structures` then hold
    /// its per-structure surfaces and no volumes.
    pub conforming: Option<ConformingMesh>,
    /// Where the cached copy lives.
    pub cache_dir: PathBuf,
    /// True when read from the cache.
    pub from_cache: bool,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn cache_key(fingerprint: &str, diagnosis: &Diagnosis, opts: &TemplateOptions) -> String {
    let mut h = Sha256::new();
    h.update(TEMPLATE_CACHE_VERSION.to_le_bytes());
    h.update(fingerprint.as_bytes());
    for w in diagnosis.vector() {
        h.update(w.to_le_bytes());
    }
    h.update(opts.key_text().as_bytes());
    hex(&h.finalize())[..24].to_string()
}

/// A template vertex whose cube coordinate passes this is warned about: the
/// push starts from its atanh (1.83 cube half-widths here), far outside the
/// cube the flow was trained on, where nothing keeps the flow from folding.
/// The shipped model's sweep types reach 0.72-0.83. Table 4's displacement
/// ablation reaches 0.72-0.92 except its VSD+PuA (PA at 0.9996), the one
/// type whose subjects failed the gates (5 of 20).
pub const CUBE_REACH_WARNING: f64 = 0.95;

impl TypeTemplate {
    /// The largest |cube coordinate| over the template's vertices.
    pub fn cube_reach(&self, mapping: &CubeMapping) -> f64 {
        let vertices: Box<dyn Iterator<Item = &[f64; 3]>> = match &self.conforming {
            Some(c) => Box::new(c.volume.vertices.iter()),
            None => Box::new(
                self.structures
                    .iter()
                    .flat_map(|s| s.surface.vertices.iter()),
            ),
        };
        vertices
            .flat_map(|v| mapping.to_cube(*v))
            .fold(0.0, |m, x| m.max(x.abs()))
    }
}

/// `report.json` of `chdmesh template` (fields in the order it has always
/// written them).
#[derive(Debug, serde::Serialize)]
pub struct TemplateReport {
    /// Where the template is cached.
    pub cache: String,
    /// The largest |cube coordinate| of its vertices (warned above
    /// [`CUBE_REACH_WARNING`]).
    pub cube_reach: f64,
    /// Its label map's diagnosis, as meshed (each structure's largest
    /// component: the model's argmax has stray voxels the meshers drop).
    pub diagnosis_of_template: String,
    pub model: String,
    pub model_fingerprint: String,
    #[serde(rename = "type")]
    pub type_: String,
    pub validation: crate::volume::validate::ValidationReport,
}

impl TypeTemplate {
    /// The template validated (as one conforming volume, or as the
    /// per-structure surfaces together) and diagnosed as meshed.
    pub fn report(&self, model: &LoadedModel) -> Result<TemplateReport> {
        use crate::volume::validate;
        let name = format!("template {}", self.diagnosis);
        let validation = match &self.conforming {
            Some(c) => validate::validate_conforming(&name, c, &Default::default())?,
            None => {
                let surfaces: Vec<TriMesh> =
                    self.structures.iter().map(|s| s.surface.clone()).collect();
                validate::validate_surface(&name, &TriMesh::merge(&surfaces), &Default::default())?
            }
        };
        let mut meshed = self.label_map.clone();
        crate::diagnose::keep_largest_components(&mut meshed);
        let topo = crate::diagnose::analyse(&meshed, crate::diagnose::DEFAULT_MIN_CONTACT_MM2);
        Ok(TemplateReport {
            cache: self.cache_dir.display().to_string(),
            cube_reach: self.cube_reach(&model.config.mapping),
            diagnosis_of_template: topo.diagnosis_text(),
            model: model.dir.display().to_string(),
            model_fingerprint: model.fingerprint.clone(),
            type_: self.diagnosis.to_string(),
            validation,
        })
    }
}

/// The warning for a template of `diagnosis` reaching `reach` (see
/// [`CUBE_REACH_WARNING`]), None below it.
pub fn cube_reach_warning(diagnosis: &Diagnosis, reach: f64) -> Option<String> {
    (reach > CUBE_REACH_WARNING).then(|| {
        format!(
            "warning: the type template of {diagnosis} reaches {reach:.4} of the model's cube \
             (above {CUBE_REACH_WARNING}): the push starts there from outside the region the \
             flow was trained on, so its subjects may fold; check their gates"
        )
    })
}

/// The type template of `diagnosis` (see the module docs): from
/// `<cache_root>/<key>/` when present and intact, else built and cached.
/// Warns on stderr when it reaches the cube's face ([`cube_reach_warning`]).
pub fn type_template(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    opts: &TemplateOptions,
    cache_root: &Path,
) -> Result<TypeTemplate> {
    let t = read_or_build(model, diagnosis, opts, cache_root)?;
    if let Some(w) = cube_reach_warning(diagnosis, t.cube_reach(&model.config.mapping)) {
        eprintln!("{w}");
    }
    Ok(t)
}

fn read_or_build(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    opts: &TemplateOptions,
    cache_root: &Path,
) -> Result<TypeTemplate> {
    model.model.require_template()?;
    let dir = cache_root.join(cache_key(&model.fingerprint, diagnosis, opts));
    match read_cached(&dir, diagnosis) {
        Ok(t) => return Ok(t),
        // An entry that does not read back whole is not trusted: it is
        // removed and rebuilt (the rename below needs the name free).
        Err(e) if dir.exists() => {
            eprintln!(
                "template cache entry {} unreadable ({e}); rebuilding it",
                dir.display()
            );
            std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        }
        Err(_) => {}
    }
    let label_map = type_template_refined(
        &model.model,
        &model.config.mapping,
        diagnosis,
        opts.coarse,
        opts.levels,
    )
    .map;
    let missing: Vec<&str> = Structure::ALL
        .iter()
        .filter(|s| label_map.count(**s) == 0)
        .map(|s| s.name())
        .collect();
    if !missing.is_empty() {
        return Err(Error::Invalid(format!(
            "the type template of {diagnosis} has no {} (occupancy below 0.5 everywhere): the model cannot mesh this type",
            missing.join(", ")
        )));
    }
    let failed =
        |e: Error| Error::Invalid(format!("meshing the type template of {diagnosis}: {e}"));
    if let Some(c) = &opts.conforming {
        let conformed = crate::volume::conforming::mesh_label_map(&label_map, c).map_err(failed)?;
        if !conformed.lost.is_empty() {
            return Err(failed(Error::Invalid(format!(
                "the conforming mesher lost {}",
                conformed
                    .lost
                    .iter()
                    .map(|s| s.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))));
        }
        write_conforming_cache(&dir, &label_map, &conformed.mesh, diagnosis, opts)?;
        // What is used is what the cache holds: the entry another process
        // may have written first, and the vertices as `volume.vtu` stores
        // them, so a run that builds the template and one that reads it
        // write the same bytes.
        let mut cached = read_cached(&dir, diagnosis)?;
        cached.from_cache = false;
        return Ok(cached);
    }
    let structures = mesh_label_map(&label_map, &opts.meshing).map_err(failed)?;
    if opts.meshing.tetrahedralize {
        write_cache(&dir, &label_map, &structures, diagnosis, opts)?;
    }
    Ok(TypeTemplate {
        diagnosis: *diagnosis,
        label_map,
        structures,
        conforming: None,
        cache_dir: dir,
        from_cache: false,
    })
}

fn write_cache(
    dir: &Path,
    map: &LabelMap,
    structures: &[StructureMesh],
    d: &Diagnosis,
    opts: &TemplateOptions,
) -> Result<()> {
    // Written whole (a killed run never leaves a half-written template
    // behind); when another process cached the same template first, theirs
    // is kept.
    let complete = |d: &Path| d.join("template.json").is_file();
    write_dir_atomically(dir, ExistingDir::KeepIfComplete(&complete), |tmp| {
        nifti::write_label_map(&tmp.join("template.nii.gz"), map, LabelConvention::ImageChd)?;
        for s in structures {
            let name = s.structure.name();
            let surface = tmp.join(format!("{name}.vtp"));
            io::write_vtp(&surface, &s.surface, &Default::default())?;
            let v = s.volume.as_ref().expect("tetrahedralised");
            io::write_vtu(&tmp.join(format!("{name}.vtu")), v)?;
        }
        let meta = PerStructureCacheMeta {
            diagnosis: d.to_string(),
            diagnosis_vector: d.vector(),
            options: opts.key_text(),
            structures: structures
                .iter()
                .map(|s| CachedStructure {
                    name: s.structure.name(),
                    surface_faces: s.surface.triangles.len(),
                    surface_vertices: s.surface.vertices.len(),
                    tets: s.volume.as_ref().map_or(0, |v| v.tets.len()),
                    timings: s.timings,
                })
                .collect(),
        };
        let json = serde_json::to_string_pretty(&meta)?;
        crate::base::fsutil::write_atomic(&tmp.join("template.json"), json.as_bytes())
    })
}

/// A template over a conforming mesh.
fn conforming_template(
    diagnosis: Diagnosis,
    label_map: LabelMap,
    mesh: ConformingMesh,
    cache_dir: PathBuf,
    from_cache: bool,
) -> TypeTemplate {
    let structures = mesh
        .structures()
        .into_iter()
        .map(|s| StructureMesh {
            structure: s,
            surface: mesh.structure_surface(s),
            volume: None,
            mask_volume_ml: voxels_ml(&label_map, s),
            cleaned_mask_ml: voxels_ml(&label_map, s),
            timings: StageTimes::default(),
        })
        .collect();
    TypeTemplate {
        diagnosis,
        label_map,
        structures,
        conforming: Some(mesh),
        cache_dir,
        from_cache,
    }
}

/// The cache entry of a conforming template: the label map, `volume.vtu`
/// (the complex is recomputed from it) and `template.json`.
fn write_conforming_cache(
    dir: &Path,
    map: &LabelMap,
    mesh: &ConformingMesh,
    d: &Diagnosis,
    opts: &TemplateOptions,
) -> Result<()> {
    let complete = |d: &Path| d.join("template.json").is_file();
    write_dir_atomically(dir, ExistingDir::KeepIfComplete(&complete), |tmp| {
        nifti::write_label_map(&tmp.join("template.nii.gz"), map, LabelConvention::ImageChd)?;
        io::write_vtu(&tmp.join("volume.vtu"), &mesh.volume)?;
        let meta = ConformingCacheMeta {
            caps: mesh.caps.clone(),
            diagnosis: d.to_string(),
            diagnosis_vector: d.vector(),
            options: opts.key_text(),
            passages: mesh.passages.clone(),
            patches: crate::volume::conforming::patch_table(mesh),
            tets: mesh.volume.tets.len(),
            vertices: mesh.volume.vertices.len(),
            volume: "conforming".into(),
        };
        let json = serde_json::to_string_pretty(&meta)?;
        crate::base::fsutil::write_atomic(&tmp.join("template.json"), json.as_bytes())
    })
}

/// `template.json` of a per-structure template's cache entry (fields in
/// name order, as the files have had them).
#[derive(serde::Serialize)]
struct PerStructureCacheMeta {
    diagnosis: String,
    diagnosis_vector: [f32; 6],
    options: String,
    structures: Vec<CachedStructure>,
}

#[derive(serde::Serialize)]
struct CachedStructure {
    name: &'static str,
    surface_faces: usize,
    surface_vertices: usize,
    tets: usize,
    timings: StageTimes,
}

/// `template.json` of a conforming template's cache entry: what the
/// cached volume does not hold (the caps, tagged again on it, which gives
/// the same facets, and the fluid passages) and counts for a reader.
#[derive(serde::Serialize, serde::Deserialize)]
struct ConformingCacheMeta {
    caps: Vec<crate::volume::conforming::caps::Cap>,
    diagnosis: String,
    diagnosis_vector: [f32; 6],
    options: String,
    passages: crate::volume::conforming::domains::Passages,
    patches: Vec<crate::volume::conforming::PatchRow>,
    tets: usize,
    vertices: usize,
    volume: String,
}

/// The caps and passages a cached conforming template's `template.json`
/// records.
fn cached_caps_and_passages(
    path: &Path,
) -> Result<(
    Vec<crate::volume::conforming::caps::Cap>,
    crate::volume::conforming::domains::Passages,
)> {
    let text = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let meta: ConformingCacheMeta =
        serde_json::from_slice(&text).map_err(|e| Error::format(path, e.to_string()))?;
    Ok((meta.caps, meta.passages))
}

fn read_cached(dir: &Path, diagnosis: &Diagnosis) -> Result<TypeTemplate> {
    if !dir.join("template.json").is_file() {
        return Err(Error::Invalid("not cached".into()));
    }
    let label_map = nifti::read_label_map(&dir.join("template.nii.gz"), LabelConvention::ImageChd)?;
    if dir.join("volume.vtu").is_file() {
        let volume = io::read_volume(&dir.join("volume.vtu"))?;
        let (caps, passages) = cached_caps_and_passages(&dir.join("template.json"))?;
        let mesh = ConformingMesh::from_volume(volume)
            .map_err(|e| Error::format(dir, e.to_string()))?
            .with_caps(caps)
            .with_passages(passages);
        return Ok(conforming_template(
            *diagnosis,
            label_map,
            mesh,
            dir.to_path_buf(),
            true,
        ));
    }
    let mut structures = Vec::new();
    for s in Structure::ALL {
        let surface: TriMesh = io::read_surface(
            &dir.join(format!("{}.vtp", s.name())),
            LabelConvention::ImageChd,
        )?;
        let volume: TetMesh = io::read_volume(&dir.join(format!("{}.vtu", s.name())))?;
        let n = surface.vertices.len();
        if volume.vertices.len() < n || volume.vertices[..n] != surface.vertices[..] {
            return Err(Error::format(
                dir,
                format!(
                    "cached {} volume does not start with its surface's vertices",
                    s.name()
                ),
            ));
        }
        structures.push(StructureMesh {
            structure: s,
            mask_volume_ml: voxels_ml(&label_map, s),
            cleaned_mask_ml: voxels_ml(&label_map, s),
            surface,
            volume: Some(volume),
            timings: StageTimes::default(),
        });
    }
    Ok(TypeTemplate {
        diagnosis: *diagnosis,
        label_map,
        structures,
        conforming: None,
        cache_dir: dir.to_path_buf(),
        from_cache: true,
    })
}

/// The voxel volume (mL) of structure `s` in `map`.
fn voxels_ml(map: &LabelMap, s: Structure) -> f64 {
    map.count(s) as f64 * map.voxel_volume() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_template_at_the_cube_face_is_warned_about() {
        let d: Diagnosis = "VSD+PuA".parse().unwrap();
        assert_eq!(cube_reach_warning(&d, 0.74), None);
        let w = cube_reach_warning(&d, 0.9996).expect("a warning");
        assert!(w.contains("VSD+PuA") && w.contains("0.9996"), "{w}");
    }
}
