//! Conforming multi-domain volumes: one tetrahedral mesh of a label map in
//! which every cell carries its structure and neighbouring structures share
//! their interface triangles and vertices (CGAL Mesh_3, [`crate::ffi::cgal_mesh3`]).
//!
//! # From a label map to a mesh
//!
//! 1. Each structure keeps its largest 6-connected component; the map is
//!    cropped to its structures plus a margin, which reaches past the grid
//!    (as background) where a structure touches the grid's border.
//! 2. Each label present (background included) becomes a channel: its 0/1
//!    indicator blurred with a Gaussian of `smooth_voxels` and stored as
//!    `u8`. The label at a point is the channel with the largest trilinear
//!    interpolation, so the channels form a smooth partition of space: the
//!    interfaces follow the voxels' boundaries without their staircase,
//!    islands and 1-voxel bridges thinner than the blur fall away, and
//!    structures touching only through voxel edges or corners are no
//!    special case (the same argmax decides everywhere).
//! 3. Seeds: one segment per label pair and block of voxels where the
//!    labels at neighbouring voxel centres differ, so that Mesh_3 starts on
//!    every component of every interface.
//! 4. Mesh_3 with facet and cell criteria, sliver perturbation and
//!    exudation, in a child process with a time limit.
//! 5. Back to world coordinates through the map's affine (cells and facets
//!    re-oriented when the affine flips handedness).
//! 6. Pinches (a structure meeting itself only along an edge or at a
//!    vertex) repaired by relabelling the cells there ([`repair_pinches`]),
//!    so each structure's surface is a closed 2-manifold.
//! 7. Slivers under `sliver_target_deg` (10 degrees) removed by local moves
//!    ([`remove_slivers`]: flips, drops and moves of slivers flat on a
//!    patch, smoothing, vertex insertion, patch vertices slid within nearly
//!    flat patches), then pinches checked again.
//! 8. Floating islands dropped ([`drop_floating_islands`]): a piece of a
//!    structure, not its largest, that the blur cut off from the rest and
//!    that touches nothing but background.
//!
//! Structures present in the map that the blurred argmax loses (a
//! one-voxel structure, a sheet thinner than the blur) are listed in
//! [`Conformed::lost`] by name, not an error; a map whose every structure
//! is lost is an error.

use std::collections::BTreeMap;

use nalgebra::Vector4;

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::ffi::cgal_mesh3;
use crate::labelmap::blur::gaussian_blur;
use crate::labelmap::{Crop, LabelMap};
use crate::mesh::{TetMesh, TriMesh};

pub mod caps;
pub mod domains;
mod islands;
mod pinch;
mod slivers;
pub use islands::{drop_floating_islands, Islands};
pub use pinch::{pinches, repair_pinches, PinchRepair};
pub use slivers::{remove_slivers, SliverRemoval};

/// How volumes are built: one conforming multi-domain mesh (the default),
/// or each structure on its own (remeshed surface, TetGen), whose surfaces
/// may cross between structures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VolumeKind {
    #[default]
    Conforming,
    PerStructure,
}

impl std::str::FromStr for VolumeKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "conforming" => Ok(VolumeKind::Conforming),
            "per-structure" => Ok(VolumeKind::PerStructure),
            _ => Err(format!(
                "unknown volume kind '{s}' (expected conforming or per-structure)"
            )),
        }
    }
}

impl VolumeKind {
    /// The template options' conforming part for this kind at `edge_mm`.
    pub fn template_options(self, edge_mm: f64) -> Option<ConformingOptions> {
        (self == VolumeKind::Conforming).then(|| ConformingOptions::template(edge_mm))
    }
}

impl std::fmt::Display for VolumeKind {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(match self {
            VolumeKind::Conforming => "conforming",
            VolumeKind::PerStructure => "per-structure",
        })
    }
}

/// Steps 6 to 8 of the module docs.
fn repair_cells(
    volume: &mut TetMesh,
    sliver_target_deg: f64,
) -> (PinchRepair, SliverRemoval, Islands) {
    let mut pinches = repair_pinches(volume);
    let slivers = remove_slivers(volume, sliver_target_deg);
    // The sliver moves keep every patch a manifold; checked, as the repair
    // is cheap.
    let after = repair_pinches(volume);
    pinches.relabelled += after.relabelled;
    pinches.removed += after.removed;
    pinches.left = after.left;
    let islands = drop_floating_islands(volume);
    (pinches, slivers, islands)
}

/// The mesher's settings (mm and degrees).
#[derive(Clone, Debug, PartialEq)]
pub struct ConformingOptions {
    /// Target edge length on the patches: Mesh_3's facet size.
    pub edge_mm: f64,
    /// Cell size as a multiple of `edge_mm`: interior cells may be larger
    /// than the patches' triangles (the surfaces carry the geometry; every
    /// interior vertex costs the flow push time).
    pub cell_size_ratio: f64,
    /// Largest distance from a facet's circumcentre to the surface, as a
    /// fraction of the edge length.
    pub facet_distance_ratio: f64,
    /// Smallest facet angle (Mesh_3 terminates for <= 30 degrees).
    pub facet_angle_deg: f64,
    /// Cells' radius-edge bound (termination needs > 2).
    pub radius_edge_ratio: f64,
    /// Gaussian sigma of the label channels, in voxels.
    pub smooth_voxels: f64,
    /// Dihedral-angle targets of sliver perturbation and exudation.
    pub perturb_deg: f64,
    pub exude_deg: f64,
    /// ODT smoothing iterations before them (0 = none).
    pub odt_iterations: u32,
    /// Cells with a smaller dihedral angle get the local moves of
    /// [`remove_slivers`] after Mesh_3 (0 = none).
    pub sliver_target_deg: f64,
    /// Wall-clock limit of one Mesh_3 run (s).
    pub time_limit_s: f64,
    pub seed: u32,
    /// Cut the vessels' free ends flat and tag them as named caps
    /// ([`caps`]).
    pub caps: bool,
}

impl Default for ConformingOptions {
    fn default() -> Self {
        ConformingOptions {
            edge_mm: 1.5,
            cell_size_ratio: 1.0,
            facet_distance_ratio: 0.1,
            facet_angle_deg: 25.0,
            radius_edge_ratio: 2.5,
            smooth_voxels: 0.5,
            perturb_deg: 8.0,
            exude_deg: 15.0,
            odt_iterations: 0,
            sliver_target_deg: 10.0,
            time_limit_s: 900.0,
            seed: 0,
            caps: true,
        }
    }
}

impl ConformingOptions {
    /// The template stage's settings at `edge_mm`. The channels are
    /// blurred by half a voxel only (as for segmentations, where a wider
    /// blur shrinks thin vessels by over 2 %): the model keeps structures
    /// apart by gaps of a voxel or two (the atrial septum of a type without
    /// ASD), and a wider blur would close them into a contact the diagnosis
    /// reads as a defect.
    ///
    /// Interior cells are 1.5 times the patches' edge, and the facets may
    /// lie 0.2 edges from the surface (0.1 for segmentations, where thin
    /// vessels need it to stay within 2 % of their voxel volume): every vertex costs
    /// each subject's flow push, and the surfaces carry the anatomy (on the
    /// shipped model's Normal template at 2 mm: 33 k vertices instead of
    /// 54 k, mean scaled Jacobian 0.44 instead of 0.55).
    pub fn template(edge_mm: f64) -> ConformingOptions {
        ConformingOptions {
            edge_mm,
            cell_size_ratio: 1.5,
            facet_distance_ratio: 0.2,
            smooth_voxels: 0.5,
            ..ConformingOptions::default()
        }
    }

    /// Everything that changes the result, as one line (cache keys).
    pub fn key_text(&self) -> String {
        format!("{self:?}")
    }

    fn check(&self) -> Result<()> {
        let finite_pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::Invalid(format!(
                    "{name} is {v} (must be finite and > 0)"
                )))
            }
        };
        finite_pos("the edge length", self.edge_mm)?;
        finite_pos("the facet distance ratio", self.facet_distance_ratio)?;
        finite_pos("the cell size ratio", self.cell_size_ratio)?;
        finite_pos("the time limit", self.time_limit_s)?;
        if !(self.facet_angle_deg > 0.0 && self.facet_angle_deg <= 30.0) {
            return Err(Error::Invalid(format!(
                "facet angle {} degrees (Mesh_3 needs 0 < angle <= 30)",
                self.facet_angle_deg
            )));
        }
        if !(self.radius_edge_ratio > 2.0 && self.radius_edge_ratio.is_finite()) {
            return Err(Error::Invalid(format!(
                "radius-edge ratio {} (Mesh_3 needs > 2)",
                self.radius_edge_ratio
            )));
        }
        if !(0.0..=30.0).contains(&self.sliver_target_deg) {
            return Err(Error::Invalid(format!(
                "sliver target {} degrees (0 to 30)",
                self.sliver_target_deg
            )));
        }
        if !(0.0..=8.0).contains(&self.smooth_voxels) {
            return Err(Error::Invalid(format!(
                "channel smoothing {} voxels (0 to 8)",
                self.smooth_voxels
            )));
        }
        Ok(())
    }
}

/// One side of a facet: the structure it bounds, and what lies across
/// (`None` = background).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Patch {
    pub inside: Structure,
    pub outside: Option<Structure>,
}

impl Patch {
    /// `LV|Myo`, `Ao|background`.
    pub fn name(&self) -> String {
        format!(
            "{}|{}",
            self.inside.name(),
            self.outside.map_or("background", |s| s.name())
        )
    }

    /// The name as an identifier (Gmsh physical names, info.json's
    /// markers): `LV_Myo`, `Ao_background`.
    pub fn key(&self) -> String {
        self.name().replace('|', "_")
    }

    /// The patch's number in every exported file, the same for every mesh:
    /// 10 x the inside label + the outside label (0 for background), e.g.
    /// LV|Myo 15, LV|RV 12, Ao|background 60. Unique because the inside
    /// label is the smaller one.
    pub fn tag(&self) -> i32 {
        10 * i32::from(self.inside.label()) + self.outside.map_or(0, |s| i32::from(s.label()))
    }
}

/// A conforming multi-domain mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ConformingMesh {
    /// Every cell, `regions` = structure label.
    pub volume: TetMesh,
    /// Every boundary and interface triangle once, indices into the
    /// volume's vertices, the normal pointing out of `patches[f].inside`.
    pub facets: Vec<[u32; 3]>,
    pub patches: Vec<Patch>,
    /// The vessel caps ([`caps`]), and each facet's cap (index into
    /// `caps`; empty when there is none): a cap's facets stay in their
    /// patch (`S|background`) and are also named as the cap.
    pub caps: Vec<caps::Cap>,
    pub facet_caps: Vec<Option<u8>>,
    /// Which pool|pool interfaces are open in the fluid
    /// ([`domains::Passages`]; a volume read back has the by-kind default).
    pub passages: domains::Passages,
    /// Which facets are epicardial facets of the solid's base
    /// ([`domains::base_facets`]): decided on the mesh's geometry the
    /// first time they are asked for ([`ConformingMesh::base`]) and kept
    /// through later moves ([`ConformingMesh::with_vertices`]), so every
    /// subject of a type has its template's base.
    base_facets: std::sync::OnceLock<Vec<bool>>,
}

impl ConformingMesh {
    /// The mesh of a labelled tet volume: its facets are every tet face
    /// with background or a cell of another structure across, oriented out
    /// of the smaller label's cell, sorted by their vertex indices (so the
    /// same volume always gives the same complex).
    pub fn from_volume(volume: TetMesh) -> Result<ConformingMesh> {
        // Outward faces of a positively oriented tet (VTK order).
        const FACES: [[usize; 3]; 4] = [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]];
        let mut faces: Vec<([u32; 3], u32, u8)> = Vec::with_capacity(4 * volume.tets.len());
        for (t, tet) in volume.tets.iter().enumerate() {
            for (f, face) in FACES.iter().enumerate() {
                let mut key = face.map(|c| tet[c]);
                key.sort_unstable();
                faces.push((key, t as u32, f as u8));
            }
        }
        faces.sort_unstable();
        let structure = |t: u32| {
            let l = volume.regions[t as usize];
            Structure::from_label(l)
                .ok_or_else(|| Error::Invalid(format!("cell {t} has label {l}, not a structure")))
        };
        let oriented = |t: u32, f: u8| FACES[f as usize].map(|c| volume.tets[t as usize][c]);
        let (mut facets, mut patches) = (Vec::new(), Vec::new());
        let mut i = 0;
        while i < faces.len() {
            let same = faces[i..].iter().take_while(|x| x.0 == faces[i].0).count();
            if same > 2 {
                return Err(Error::Invalid(format!(
                    "face {:?} is shared by {same} cells (not a tetrahedral mesh)",
                    faces[i].0
                )));
            }
            let (_, t, f) = faces[i];
            let a = structure(t)?;
            if same == 1 {
                facets.push(oriented(t, f));
                patches.push(Patch {
                    inside: a,
                    outside: None,
                });
            } else {
                let (_, u, g) = faces[i + 1];
                let b = structure(u)?;
                if a != b {
                    let (t, f, inside, outside) = if a < b { (t, f, a, b) } else { (u, g, b, a) };
                    facets.push(oriented(t, f));
                    patches.push(Patch {
                        inside,
                        outside: Some(outside),
                    });
                }
            }
            i += same;
        }
        Ok(ConformingMesh {
            volume,
            facets,
            patches,
            caps: Vec::new(),
            facet_caps: Vec::new(),
            passages: domains::Passages::default(),
            base_facets: Default::default(),
        })
    }

    /// A patch complex read without its volume (`surfaces.vtp`): the
    /// faces, each with the structure inside and the one outside (`None`:
    /// background), over `vertices`; no cells.
    pub fn from_complex(
        vertices: Vec<[f64; 3]>,
        facets: Vec<[u32; 3]>,
        patches: Vec<Patch>,
    ) -> ConformingMesh {
        ConformingMesh {
            volume: TetMesh {
                vertices,
                ..TetMesh::default()
            },
            facets,
            patches,
            ..ConformingMesh::default()
        }
    }

    /// The structures that have cells or, read without cells, patches, in
    /// label order.
    pub fn structures(&self) -> Vec<Structure> {
        let mut seen = [false; 8];
        for &r in &self.volume.regions {
            seen[r as usize & 7] = true;
        }
        for p in &self.patches {
            seen[p.inside.label() as usize] = true;
            if let Some(o) = p.outside {
                seen[o.label() as usize] = true;
            }
        }
        Structure::ALL
            .into_iter()
            .filter(|s| seen[s.label() as usize])
            .collect()
    }

    /// The closed surface of `s`: its facets, outward, over the volume's
    /// vertex numbering (unused vertices included), labelled with `s`.
    pub fn surface_over_volume(&self, s: Structure) -> TriMesh {
        let mut triangles = Vec::new();
        for (f, p) in self.facets.iter().zip(&self.patches) {
            if p.inside == s {
                triangles.push(*f);
            } else if p.outside == Some(s) {
                triangles.push([f[0], f[2], f[1]]);
            }
        }
        TriMesh {
            vertices: self.volume.vertices.clone(),
            labels: vec![s.label(); triangles.len()],
            triangles,
        }
    }

    /// [`Self::surface_over_volume`] with only its own vertices, in the
    /// order of the volume's numbering.
    pub fn structure_surface(&self, s: Structure) -> TriMesh {
        compact(&self.surface_over_volume(s))
    }

    /// Every facet once (the patch complex), over the volume's vertices,
    /// labelled with its inside structure.
    pub fn complex(&self) -> TriMesh {
        TriMesh {
            vertices: self.volume.vertices.clone(),
            triangles: self.facets.clone(),
            labels: self.patches.iter().map(|p| p.inside.label()).collect(),
        }
    }

    /// Vertices on any facet (boundary or interface): the ones untangling
    /// must not move.
    pub fn on_patches(&self) -> Vec<bool> {
        let mut on = vec![false; self.volume.vertices.len()];
        for f in &self.facets {
            for &v in f {
                on[v as usize] = true;
            }
        }
        on
    }

    /// Area (mm^2) of every patch present, in patch order.
    pub fn patch_areas(&self) -> BTreeMap<Patch, f64> {
        let mut areas = BTreeMap::new();
        for (f, p) in self.facets.iter().zip(&self.patches) {
            let [a, b, c] = f.map(|v| self.volume.vertices[v as usize]);
            *areas.entry(*p).or_insert(0.0) += crate::base::geom::triangle_area(a, b, c);
        }
        areas
    }

    /// Volume (mL) of each structure's cells.
    pub fn structure_volumes_ml(&self) -> [f64; 8] {
        let mut ml = [0.0; 8];
        for (t, &r) in self.volume.tets.iter().zip(&self.volume.regions) {
            let p = t.map(|v| self.volume.vertices[v as usize]);
            ml[r as usize & 7] += crate::mesh::untangle::signed_volume(p) / 1000.0;
        }
        ml
    }

    /// The cells of `s` alone, over their own vertices (volume order).
    pub fn structure_volume(&self, s: Structure) -> TetMesh {
        let mut tets: Vec<[u32; 4]> = Vec::new();
        for (t, &r) in self.volume.tets.iter().zip(&self.volume.regions) {
            if r == s.label() {
                tets.push(*t);
            }
        }
        let vertices = compact_vertices(&self.volume.vertices, &mut tets);
        TetMesh {
            vertices,
            regions: vec![s.label(); tets.len()],
            tets,
        }
    }

    /// The same mesh with new vertex positions (connectivity shared).
    pub fn with_vertices(&self, vertices: Vec<[f64; 3]>) -> ConformingMesh {
        ConformingMesh {
            volume: TetMesh {
                vertices,
                tets: self.volume.tets.clone(),
                regions: self.volume.regions.clone(),
            },
            facets: self.facets.clone(),
            patches: self.patches.clone(),
            caps: self.caps.clone(),
            facet_caps: self.facet_caps.clone(),
            passages: self.passages.clone(),
            base_facets: self.base_facets.clone(),
        }
    }

    /// Per facet, whether it is an epicardial facet of the solid's base
    /// (field `base_facets`).
    pub fn base(&self) -> &[bool] {
        self.base_facets.get_or_init(|| domains::base_facets(self))
    }

    /// The same mesh with `caps` tagged on its facets ([`caps::tag_facets`]).
    pub fn with_caps(mut self, caps: Vec<caps::Cap>) -> ConformingMesh {
        self.facet_caps = if caps.is_empty() {
            Vec::new()
        } else {
            caps::tag_facets(&self, &caps, CAP_PLANE_TOLERANCE_MM)
        };
        self.caps = caps;
        self
    }

    /// The same mesh with `passages` open in its fluid.
    pub fn with_passages(mut self, passages: domains::Passages) -> ConformingMesh {
        self.passages = passages;
        self
    }

    /// Facet `f`'s number in exported files: its cap's tag
    /// ([`caps::CapId::tag`]) on a cap, [`domains::BASE_TAG`] on the
    /// epicardium's part of the base, else its patch's ([`Patch::tag`]).
    pub fn facet_tag(&self, f: usize) -> i32 {
        match self.cap_of(f) {
            Some(c) => c.id.tag(),
            None if self.is_epicardial_base(f) => domains::BASE_TAG,
            None => self.patches[f].tag(),
        }
    }

    /// Whether facet `f` is an epicardial (Myo|background) facet of the
    /// solid's base ([`domains::solid_faces`]).
    pub fn is_epicardial_base(&self, f: usize) -> bool {
        let p = self.patches[f];
        if p.inside != crate::base::anatomy::Structure::Myo || p.outside.is_some() {
            return false;
        }
        self.base().get(f).copied().unwrap_or(false)
    }

    /// Facet `f`'s name in exported files: its cap's (`SVC`), `base` for
    /// the epicardium's part of the solid's base, or its patch's key
    /// (`LV_Myo`).
    pub fn facet_key(&self, f: usize) -> String {
        match self.cap_of(f) {
            Some(c) => c.name.clone(),
            None if self.is_epicardial_base(f) => "base".into(),
            None => self.patches[f].key(),
        }
    }

    /// The cap facet `f` belongs to, if any.
    pub fn cap_of(&self, f: usize) -> Option<&caps::Cap> {
        self.facet_caps
            .get(f)
            .copied()
            .flatten()
            .map(|c| &self.caps[c as usize])
    }
}

/// How far (mm) a facet's corners may lie from a cap's plane to be on the
/// cap: Mesh_3 puts surface vertices on the labelling's boundary to a
/// relative error of 1e-5 of the domain's size.
const CAP_PLANE_TOLERANCE_MM: f64 = 0.02;

/// A surface with its unused vertices dropped (order kept).
pub(crate) fn compact(m: &TriMesh) -> TriMesh {
    let mut triangles = m.triangles.clone();
    let vertices = compact_vertices(&m.vertices, &mut triangles);
    TriMesh {
        vertices,
        triangles,
        labels: m.labels.clone(),
    }
}

/// The vertices `cells` use, in their original order, with `cells`
/// renumbered onto them.
fn compact_vertices<const N: usize>(
    vertices: &[[f64; 3]],
    cells: &mut [[u32; N]],
) -> Vec<[f64; 3]> {
    let mut id = vec![u32::MAX; vertices.len()];
    for c in cells.iter() {
        for &v in c {
            id[v as usize] = 0;
        }
    }
    let mut kept = Vec::new();
    for (v, slot) in id.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = kept.len() as u32;
            kept.push(vertices[v]);
        }
    }
    for c in cells.iter_mut() {
        *c = c.map(|v| id[v as usize]);
    }
    kept
}

/// A mesh and what the mesher lost.
#[derive(Clone, Debug)]
pub struct Conformed {
    pub mesh: ConformingMesh,
    /// Structures in the map with no cell in the mesh.
    pub lost: Vec<Structure>,
    /// Cells relabelled or removed to undo pinches.
    pub pinches: PinchRepair,
    /// The sliver pass after Mesh_3.
    pub slivers: SliverRemoval,
    /// Floating pieces of structures dropped after meshing.
    pub islands: Islands,
    /// Voxel volume (mL) of each label after the cleaning and the caps' cuts
    /// (what was meshed).
    pub voxel_ml: [f64; 8],
    /// Voxel volume (mL) of each label that the cleaning removed (islands,
    /// parts joined only through voxel edges or corners).
    pub cleaned_ml: [f64; 8],
    pub seconds: f64,
    /// Mesh_3's stages: time, vertices and cells after each.
    pub log: String,
    /// The vessel ends found, capped or not.
    pub caps: caps::CapReport,
    /// Each cap as meshed: facets, area, flatness.
    pub cap_shapes: Vec<caps::CapShape>,
    /// Why each passage open in the fluid is open.
    pub passage_evidence: Vec<domains::PassageEvidence>,
    /// Septal defects `diagnose` could not decide on: their passages stay
    /// closed unless listed.
    pub uncertain: Vec<crate::base::anatomy::Defect>,
}

/// What a structure of the map lost on its way into the mesh, as shares
/// of its voxel volume (after the caps' cuts).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Kept {
    pub structure: Structure,
    /// Dropped whole: parts apart from its largest component (the cleaning)
    /// and floating islands after meshing.
    pub dropped_share: f64,
    /// The meshed surface's shortfall against the voxels it kept (Mesh_3
    /// rounds the voxel staircase off: a few % on 3 mm voxels).
    pub shortfall_share: f64,
}

/// A dropped share above which `mesh` warns: stray voxels of a
/// segmentation stay below it (0 on the real CT map).
pub const DROPPED_SHARE_WARNING: f64 = 0.01;
/// A shortfall above which `mesh` warns (0.3 % at most on the real CT map
/// at 1.5 mm, up to 5 % on 3 mm phantoms).
pub const SHORTFALL_SHARE_WARNING: f64 = 0.10;
/// The share lost in all above which the mesh is no longer the map's
/// structure (one in pieces of similar size, or lost): a gate failure.
pub const LOST_SHARE_GATE: f64 = 0.25;

impl Kept {
    /// From volumes (mL): what the map had, the voxels kept for meshing
    /// (the rest dropped whole) and what the mesh holds of them.
    pub fn of(structure: Structure, had_ml: f64, kept_ml: f64, meshed_ml: f64) -> Kept {
        let share = |part: f64, whole: f64| {
            if whole > 0.0 {
                (part / whole).clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        Kept {
            structure,
            dropped_share: share(had_ml - kept_ml, had_ml),
            shortfall_share: share(kept_ml - meshed_ml, kept_ml),
        }
    }

    pub fn lost_share(&self) -> f64 {
        (self.dropped_share + self.shortfall_share).min(1.0)
    }

    pub fn warned(&self) -> bool {
        self.dropped_share > DROPPED_SHARE_WARNING || self.shortfall_share > SHORTFALL_SHARE_WARNING
    }
}

impl Conformed {
    /// What each structure of the map kept in the mesh.
    pub fn kept(&self) -> Vec<Kept> {
        let mesh_ml = self.mesh.structure_volumes_ml();
        Structure::ALL
            .into_iter()
            .filter_map(|s| {
                let l = s.label() as usize;
                let had = self.voxel_ml[l] + self.cleaned_ml[l];
                // Islands are dropped whole, after meshing.
                let kept = self.voxel_ml[l] - self.islands.ml[l];
                (had > 0.0).then(|| Kept::of(s, had, kept, mesh_ml[l]))
            })
            .collect()
    }
}

/// Largest channel array the mesher allocates (bytes): a 0.5 mm CT crop of
/// a whole heart needs about 0.3 GB.
const MAX_CHANNEL_BYTES: usize = 3 << 30;

/// The contact area that makes two pools' interface a passage: `diagnose`'s.
const MIN_CONTACT: f64 = crate::diagnose::DEFAULT_MIN_CONTACT_MM2;

/// What the mesh of a label map opens to flow where the map's own reading
/// is not taken as it is: the passages between pools, and vessels to cap
/// on the wall where the map shows no free end of them
/// ([`caps::WALL_VESSELS`]).
#[derive(Clone, Debug, Default)]
pub struct Openings {
    pub passages: domains::PassageChoice,
    pub wall_caps: Vec<caps::Vessel>,
}

/// Meshes every structure of `map` into one conforming mesh (module docs),
/// with the passages as the map reads.
pub fn mesh_label_map(map: &LabelMap, opts: &ConformingOptions) -> Result<Conformed> {
    mesh_label_map_with(map, opts, &Openings::default())
}

/// [`mesh_label_map`] with the passages and caps `openings` asks for.
pub fn mesh_label_map_with(
    map: &LabelMap,
    opts: &ConformingOptions,
    openings: &Openings,
) -> Result<Conformed> {
    opts.check()?;
    let clock = std::time::Instant::now();
    let counts = map.label_counts();
    let present = present_structures(&counts)?;
    // Islands, and parts joined only through voxel edges or corners, go
    // (each structure keeps its largest 6-connected component), as in the
    // per-structure path: a stray voxel of one structure inside another is
    // segmentation noise, and meshed it would be a false contact.
    let mut clean = map.clone();
    crate::diagnose::keep_largest_components(&mut clean);
    let map = &clean;
    let reading = crate::diagnose::analyse(map, MIN_CONTACT);
    let passages = domains::Passages::chosen(&openings.passages, &reading)?;
    let passage_evidence = passages.evidence(&reading);
    let kept = map.label_counts();
    let margin = (3.0 * opts.smooth_voxels).ceil() as usize + 2;
    let crop = Window::around_foreground(map, margin);
    let labels: Vec<u8> = std::iter::once(0)
        .chain(present.iter().map(|s| s.label()))
        .collect();
    check_channel_bytes(&crop, labels.len())?;
    let spacing = map.spacing();
    let (channels, mut cap_report) =
        capped_channels(map, &crop, &labels, opts, &reading, &openings.wall_caps);
    let field = cgal_mesh3::Field {
        dims: crop.dims,
        spacing,
        labels: &labels,
        channels: &channels,
    };
    let seeds = seed_segments(&field, opts.edge_mm);
    let complex = cgal_mesh3::mesh_field(&field, &seeds, &criteria(map, &crop, opts))?;
    let log = complex.log.clone();
    let mut volume = to_world(complex, map, &crop);
    let (pinches, slivers, islands) = repair_cells(&mut volume, opts.sliver_target_deg);
    // The facets come from the cells alone, so that a mesh read back from
    // volume.vtu has the very same complex.
    let mut mesh = ConformingMesh::from_volume(volume)?
        .with_caps(cap_report.caps.clone())
        .with_passages(passages);
    caps::flatten_rims(&mut mesh, 0.5 * opts.edge_mm, opts.sliver_target_deg);
    caps::drop_lost_caps(&mut mesh, &mut cap_report);
    let cap_shapes = caps::planarity(&mesh);
    let meshed = mesh.structures();
    let lost = present
        .into_iter()
        .filter(|s| !meshed.contains(s))
        .collect();
    if meshed.is_empty() {
        return Err(Error::Invalid(format!("Mesh_3 produced no cell ({log})")));
    }
    let ml = |c: usize| c as f64 * map.voxel_volume() / 1000.0;
    let voxel_ml = std::array::from_fn(|l| ml(kept[l]) - cap_report.cut_ml[l]);
    let cleaned_ml = std::array::from_fn(|l| ml(counts[l] - kept[l]));
    Ok(Conformed {
        mesh,
        lost,
        pinches,
        slivers,
        islands,
        voxel_ml,
        cleaned_ml,
        seconds: clock.elapsed().as_secs_f64(),
        log,
        caps: cap_report,
        cap_shapes,
        passage_evidence,
        uncertain: reading.uncertain.clone(),
    })
}

/// The structures with voxels (`counts` per label); none is an error.
fn present_structures(counts: &[usize; 8]) -> Result<Vec<Structure>> {
    let present: Vec<Structure> = Structure::ALL
        .into_iter()
        .filter(|s| counts[s.label() as usize] > 0)
        .collect();
    if present.is_empty() {
        return Err(Error::Invalid(
            "the label map holds no structure (all background)".into(),
        ));
    }
    Ok(present)
}

/// The mesher's `channels` label channels over `crop` fit
/// [`MAX_CHANNEL_BYTES`] (checked before allocating).
fn check_channel_bytes(crop: &Window, channels: usize) -> Result<()> {
    let bytes = crop.voxels().saturating_mul(channels);
    if bytes > MAX_CHANNEL_BYTES {
        return Err(Error::Invalid(format!(
            "the structures span {:?} voxels: {} label channels would take {:.1} GB (limit {:.1} GB); resample the map to a coarser spacing first (chdmesh resample)",
            crop.dims,
            channels,
            bytes as f64 / 1e9,
            MAX_CHANNEL_BYTES as f64 / 1e9
        )));
    }
    Ok(())
}

/// The label channels with the vessels' ends cut flat ([`caps`]) when
/// `opts.caps`, and what the cap search found.
fn capped_channels(
    map: &LabelMap,
    crop: &Window,
    labels: &[u8],
    opts: &ConformingOptions,
    reading: &crate::diagnose::TopologyReport,
    wall_caps: &[caps::Vessel],
) -> (Vec<u8>, caps::CapReport) {
    let mut channels = label_channels(map, crop, labels, opts.smooth_voxels);
    if !opts.caps {
        return (channels, caps::CapReport::default());
    }
    let report = caps::find_caps_with(map, reading, wall_caps);
    let ramp_mm = map.spacing().iter().cloned().fold(0.0, f64::max);
    caps::cut_channels(
        &report.caps,
        &mut channels,
        labels,
        |v| crop.world(map, v),
        ramp_mm,
    );
    (channels, report)
}

fn criteria(map: &LabelMap, crop: &Window, o: &ConformingOptions) -> cgal_mesh3::Criteria {
    // The vertex cap: twenty times what a uniform mesh of the crop's box
    // at the edge length would need (about 1.5 V / h^3 vertices).
    let s = map.spacing();
    let box_mm3: f64 = (0..3).map(|a| crop.dims[a] as f64 * s[a]).product();
    let expected = 1.5 * box_mm3 / o.edge_mm.powi(3);
    cgal_mesh3::Criteria {
        facet_angle: o.facet_angle_deg,
        facet_size: o.edge_mm,
        facet_distance: o.facet_distance_ratio * o.edge_mm,
        cell_radius_edge_ratio: o.radius_edge_ratio,
        cell_size: o.cell_size_ratio * o.edge_mm,
        relative_error: 1e-5,
        perturb_bound: o.perturb_deg,
        exude_bound: o.exude_deg,
        odt_iterations: o.odt_iterations,
        max_vertices: (20.0 * expected).min(5e7) as u64 + 100_000,
        seed: o.seed,
        time_limit_s: o.time_limit_s,
    }
}

/// The box the mesher works in: every non-background voxel grown by a
/// margin, reaching past the grid where a structure touches its border
/// (voxels outside the grid are background there), so that a vessel the
/// field of view cuts is closed at the grid's face, as its voxels are, not
/// half a voxel inside it.
#[derive(Clone, Copy, Debug)]
struct Window {
    lo: [isize; 3],
    dims: [usize; 3],
}

impl Window {
    fn around_foreground(map: &LabelMap, margin: usize) -> Window {
        let c = Crop::around(map, |l| l != 0, [0; 3]).expect("checked: structures present");
        let m = margin as isize;
        Window {
            lo: c.lo.map(|x| x as isize - m),
            dims: c.dims.map(|d| d + 2 * margin),
        }
    }

    fn voxels(&self) -> usize {
        self.dims.iter().product()
    }

    /// The label of every window voxel (x fastest; background outside the
    /// grid).
    fn labels(&self, map: &LabelMap) -> Vec<u8> {
        let mut out = vec![0u8; self.voxels()];
        let [cx, cy, cz] = self.dims;
        let at = |i: usize, a: usize| {
            let g = i as isize + self.lo[a];
            (g >= 0 && (g as usize) < map.dims[a]).then_some(g as usize)
        };
        for z in 0..cz {
            let Some(gz) = at(z, 2) else { continue };
            for y in 0..cy {
                let Some(gy) = at(y, 1) else { continue };
                for x in 0..cx {
                    if let Some(gx) = at(x, 0) {
                        out[x + cx * (y + cy * z)] = map.get(gx, gy, gz);
                    }
                }
            }
        }
        out
    }

    /// World position (mm) of window voxel `v` (x fastest).
    fn world(&self, map: &LabelMap, v: usize) -> [f64; 3] {
        let [cx, cy, _] = self.dims;
        let ijk = [v % cx, (v / cx) % cy, v / (cx * cy)];
        map.world(std::array::from_fn(|a| {
            (ijk[a] as isize + self.lo[a]) as f64
        }))
    }

    /// The window's own voxel -> world affine.
    fn affine(&self, map: &LabelMap) -> nalgebra::Matrix4<f64> {
        let shift = map.world(self.lo.map(|x| x as f64));
        let mut a = map.affine;
        for r in 0..3 {
            a[(r, 3)] = shift[r];
        }
        a
    }
}

/// The blurred indicator of each label over the crop, as `u8`, interleaved
/// (`labels.len()` bytes per voxel).
fn label_channels(map: &LabelMap, crop: &Window, labels: &[u8], sigma_voxels: f64) -> Vec<u8> {
    let k = labels.len();
    let here = crop.labels(map);
    let mut out = vec![0u8; here.len() * k];
    let mut field = vec![0f32; here.len()];
    for (c, &label) in labels.iter().enumerate() {
        for (f, &h) in field.iter_mut().zip(&here) {
            *f = f32::from(u8::from(h == label));
        }
        gaussian_blur(&mut field, crop.dims, [sigma_voxels; 3]);
        for (v, &f) in field.iter().enumerate() {
            out[v * k + c] = (f * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// The channel index with the largest value at each voxel centre.
fn centre_labels(field: &cgal_mesh3::Field) -> Vec<u8> {
    let k = field.labels.len();
    field
        .channels
        .chunks_exact(k)
        .map(|c| {
            let mut best = 0;
            for (i, &v) in c.iter().enumerate() {
                if v > c[best] {
                    best = i;
                }
            }
            best as u8
        })
        .collect()
}

/// Seed segments (grid frame): for each block of voxels about two edge
/// lengths wide and each pair of labels, the first pair of neighbouring
/// voxel centres whose labels differ. The window has background on every
/// side ([`Window`]), so every interface lies between two voxel centres.
fn seed_segments(field: &cgal_mesh3::Field, edge_mm: f64) -> Vec<[[f64; 3]; 2]> {
    let lab = centre_labels(field);
    let d = field.dims;
    let s = field.spacing;
    let min_s = s.iter().copied().fold(f64::INFINITY, f64::min);
    let block = ((2.0 * edge_mm / min_s).round() as usize).max(1);
    let at = |p: [usize; 3]| p[0] + d[0] * (p[1] + d[1] * p[2]);
    let pos = |p: [usize; 3]| [p[0] as f64 * s[0], p[1] as f64 * s[1], p[2] as f64 * s[2]];
    let mut first: BTreeMap<([usize; 3], u8, u8), [[f64; 3]; 2]> = BTreeMap::new();
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let p = [i, j, k];
                let a = lab[at(p)];
                for axis in 0..3 {
                    let mut q = p;
                    q[axis] += 1;
                    if q[axis] == d[axis] {
                        continue;
                    }
                    let b = lab[at(q)];
                    if a != b {
                        let key = [i / block, j / block, k / block];
                        first
                            .entry((key, a.min(b), a.max(b)))
                            .or_insert([pos(p), pos(q)]);
                    }
                }
            }
        }
    }
    first.into_values().collect()
}

/// The cells in world coordinates.
fn to_world(c: cgal_mesh3::Complex, map: &LabelMap, crop: &Window) -> TetMesh {
    let s = map.spacing();
    let affine = crop.affine(map);
    let vertices: Vec<[f64; 3]> = c
        .vertices
        .iter()
        .map(|p| {
            let w = affine * Vector4::new(p[0] / s[0], p[1] / s[1], p[2] / s[2], 1.0);
            [w[0], w[1], w[2]]
        })
        .collect();
    let flips = map.affine.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
    let tets = c
        .tets
        .iter()
        .map(|t| if flips { [t[0], t[1], t[3], t[2]] } else { *t })
        .collect();
    TetMesh {
        vertices,
        tets,
        regions: c.cell_labels,
    }
}

/// One patch in a report (fields in name order, as the reports have had
/// them).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PatchRow {
    pub area_mm2: f64,
    /// `LV|background`.
    pub patch: String,
    pub tag: i32,
}

/// One line per patch for reports: tag, name, area.
pub fn patch_table(mesh: &ConformingMesh) -> Vec<PatchRow> {
    mesh.patch_areas()
        .into_iter()
        .map(|(p, area_mm2)| PatchRow {
            area_mm2,
            patch: p.name(),
            tag: p.tag(),
        })
        .collect()
}
