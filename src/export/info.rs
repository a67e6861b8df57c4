//! `info.json`: what a mesh folder's numbers mean, after cardiac-geometries'
//! `info.json` and `markers.json` (markers map a name to `[tag, dim]`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::base::anatomy::Structure;
use crate::base::error::Result;
use crate::volume::conforming::caps::Flow;
use crate::volume::conforming::domains::PatchKind;
use crate::volume::conforming::ConformingMesh;

/// Bumped when the file's meaning changes.
const INFO_VERSION: u32 = 2;

/// Where a mesh came from.
#[derive(Clone, Debug, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Provenance {
    /// `chdmesh mesh` on a segmentation; `missing`: the structures it lacks
    /// (absent or degenerate by `diagnose`), meshed anyway on request.
    Segmentation {
        input: String,
        labels: String,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        missing: Vec<String>,
        /// Why each passage open in the fluid is open.
        passages: Vec<crate::volume::conforming::domains::PassageEvidence>,
    },
    /// A type template of a model (`chdmesh template`).
    Template {
        model_fingerprint: String,
        diagnosis: String,
    },
    /// A generated subject (`chdmesh generate`, `chdmesh cohort`).
    Generated {
        subject: String,
        model_fingerprint: String,
        diagnosis: String,
        code_source: String,
        seed: u64,
    },
}

#[derive(Serialize)]
struct Info<'a> {
    format: &'static str,
    version: u32,
    units: Units,
    provenance: &'a Provenance,
    /// Name -> [tag, dimension]: 3 for cells, 2 for patch facets.
    markers: BTreeMap<String, [i32; 2]>,
    /// Where each tag is stored.
    tag_arrays: BTreeMap<&'static str, &'static str>,
    /// Each patch: tag, kind, the structure it bounds, what lies across, area
    /// (caps and the base included: a cap's facets are also in its
    /// `S|background`, the base's epicardial facets in `Myo|background`).
    patches: Vec<PatchInfo>,
    /// Each vessel cap: tag, flow, plane, area and flatness.
    caps: Vec<CapInfo>,
    /// The pool pairs open to flow in the fluid (`LA|LV`, ...); every
    /// other pool|pool patch is a wall on both sides.
    fluid_passages: &'a crate::volume::conforming::domains::Passages,
    /// The fluid's connected regions (the closed contacts cut open), each
    /// with its structures and its inflow and outflow caps: a CFD model
    /// needs both in every region.
    fluid_regions: Vec<crate::volume::conforming::domains::FluidRegion>,
    /// The solid's boundary faces, which partition it (absent without a
    /// myocardium).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    solid_faces: Vec<SolidFaceInfo>,
}

/// One face of the solid's boundary: its area and the facet tags it is
/// made of in `surfaces.vtp` and `mesh.msh`.
#[derive(Serialize)]
struct SolidFaceInfo {
    name: &'static str,
    area_mm2: f64,
    facets: usize,
    tags: Vec<i32>,
    /// How the face was found (the base).
    #[serde(skip_serializing_if = "Option::is_none")]
    rule: Option<String>,
}

/// The solid's faces ([`SolidFace::of_facet`]), in role order.
fn solid_faces(mesh: &ConformingMesh) -> Vec<SolidFaceInfo> {
    use crate::volume::conforming::domains::{SolidFace, BASE_RING_MM};
    let mut faces: BTreeMap<SolidFace, SolidFaceInfo> = BTreeMap::new();
    for (f, tri) in mesh.facets.iter().enumerate() {
        let Some(role) = SolidFace::of_facet(mesh, f) else {
            continue;
        };
        let face = faces.entry(role).or_insert_with(|| SolidFaceInfo {
            name: role.name(),
            area_mm2: 0.0,
            facets: 0,
            tags: Vec::new(),
            rule: (role == SolidFace::Base).then(|| {
                format!(
                    "the myocardium against an atrium or a great artery, and its epicardium within {BASE_RING_MM} mm of a valve plane"
                )
            }),
        });
        let [a, b, c] = tri.map(|i| mesh.volume.vertices[i as usize]);
        face.area_mm2 += crate::base::geom::triangle_area(a, b, c);
        face.facets += 1;
        let tag = mesh.facet_tag(f);
        if let Err(at) = face.tags.binary_search(&tag) {
            face.tags.insert(at, tag);
        }
    }
    faces.into_values().collect()
}

#[derive(Serialize)]
struct CapInfo {
    name: String,
    tag: i32,
    structure: &'static str,
    flow: Flow,
    origin_mm: [f64; 3],
    normal: [f64; 3],
    radius_mm: f64,
    area_mm2: f64,
    /// Largest distance of its vertices from their best-fit plane.
    max_plane_deviation_mm: f64,
}

#[derive(Serialize)]
struct Units {
    length: &'static str,
    volume: &'static str,
}

#[derive(Serialize)]
struct PatchInfo {
    name: String,
    tag: i32,
    kind: PatchKind,
    inside: &'static str,
    outside: &'static str,
    area_mm2: f64,
    /// For a pool against a pool: open to flow in the fluid, or closed (a
    /// wall on each side: [`crate::volume::conforming::domains::Passages`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    open_in_fluid: Option<bool>,
}

/// Each cap of `mesh` with its shape as meshed.
fn cap_infos(mesh: &ConformingMesh) -> Vec<CapInfo> {
    mesh.caps
        .iter()
        .zip(crate::volume::conforming::caps::planarity(mesh))
        .map(|(c, shape)| CapInfo {
            name: c.name.clone(),
            tag: c.id.tag(),
            structure: c.structure().name(),
            flow: c.id.vessel.flow(),
            origin_mm: c.origin,
            normal: c.normal,
            radius_mm: c.radius_mm,
            area_mm2: shape.area_mm2,
            max_plane_deviation_mm: shape.max_plane_deviation_mm,
        })
        .collect()
}

/// Writes `dir/info.json` for `mesh`; returns its path.
pub fn write_info(
    dir: &Path,
    mesh: &ConformingMesh,
    provenance: &Provenance,
) -> Result<std::path::PathBuf> {
    let mut markers = BTreeMap::new();
    for s in mesh.structures() {
        markers.insert(s.name().to_string(), [i32::from(s.label()), 3]);
    }
    let patches: Vec<PatchInfo> = mesh
        .patch_areas()
        .into_iter()
        .map(|(p, area_mm2)| PatchInfo {
            name: p.key(),
            tag: p.tag(),
            kind: PatchKind::of(&p),
            inside: p.inside.name(),
            outside: p.outside.map_or("background", Structure::name),
            area_mm2,
            open_in_fluid: p
                .outside
                .filter(|o| o.is_blood_pool() && p.inside.is_blood_pool())
                .map(|o| mesh.passages.is_open(p.inside, o)),
        })
        .collect();
    for p in &patches {
        markers.insert(p.name.clone(), [p.tag, 2]);
    }
    let caps = cap_infos(mesh);
    for c in &caps {
        markers.insert(c.name.clone(), [c.tag, 2]);
    }
    let solid_faces = solid_faces(mesh);
    if mesh.base().iter().any(|&b| b) {
        markers.insert(
            "base".into(),
            [crate::volume::conforming::domains::BASE_TAG, 2],
        );
    }
    let info = Info {
        format: "chdmesh-info",
        version: INFO_VERSION,
        units: Units {
            length: "mm",
            volume: "mm^3",
        },
        provenance,
        markers,
        tag_arrays: BTreeMap::from([
            ("volume.vtu", "cell StructureId (= ModelRegionID)"),
            (
                "surfaces.vtp",
                "cell ModelFaceID (cap tag on caps, base tag on the epicardium's part of the base, else patch tag)",
            ),
            ("mesh.msh", "physical groups (dim 3: cells, dim 2: patches)"),
        ]),
        patches,
        caps,
        fluid_passages: &mesh.passages,
        fluid_regions: crate::volume::conforming::domains::fluid_regions(mesh),
        solid_faces,
    };
    let path = dir.join("info.json");
    crate::base::fsutil::write_atomic(&path, &serde_json::to_vec_pretty(&info)?)?;
    Ok(path)
}
