//! Mesh files: VTK XML (`.vtp` surfaces, `.vtu` volumes) and STL, read and
//! written; every output goes through [`crate::base::fsutil::write_atomically`].
//!
//! Writing ([`write_vtp`], [`write_vtu`]) uses the pure-Rust `vtkio`
//! 0.7.0-rc2: inline binary, base64, zlib-compressed blocks, UInt64 headers,
//! little endian, Float64 points, Int32 arrays, Int64 `connectivity` and
//! `offsets` as VTK writes them (vtkio's UInt64 is retyped in the XML text;
//! meshio reads UInt64 as floating point). Surfaces (`.vtp`) carry the
//! dataset-level `<FieldData>` (`Units` = "mm", `Labels` = "1 LV,2 RV,3
//! LA,4 RA,5 Myo,6 Ao,7 PA"), spliced into the XML text because vtkio drops
//! field data, as VTK's own ASCII string arrays (character codes, each
//! string ended by 0). Volumes (`.vtu`) carry none: meshio stops at a
//! string array, and FEniCS, scikit-fem and SfePy read volumes through it;
//! their label table and units are in the folder's `info.json`.
//!
//! Reading ([`read_surface`], [`read_volume`]) uses a small reader of its own
//! (quick-xml + base64 + flate2): vtkio 0.7.0-rc2 panics ("capacity overflow"
//! in its zlib block decoder) on VTK's own appended, zlib-compressed files such
//! as the real template `wh_template.vtp`, and it silently drops arrays it
//! cannot decode. The reader handles what VTK 9 writes for one piece: `ascii`,
//! inline `binary` and `appended` data (base64 or raw), no compression or
//! `vtkZLibDataCompressor`, UInt32 or UInt64 headers, either byte order, every
//! numeric scalar type. LZ4/LZMA compression and multi-piece files are errors,
//! and so are a UInt64 value above `i64::MAX` and a cell type outside 0..=255.
//!
//! Labels: the internal structure label (1..=7, [`crate::base::anatomy`]) of a
//! surface face is read from, in this order, the cell array `StructureId`
//! (always internal: it is what [`write_vtp`] writes), the cell arrays
//! `ModelFaceID` or `RegionId`, or the point array `RegionId` (a face takes
//! its vertices' common value; vertices that disagree are an error); values of
//! the last three are file values in the given [`LabelConvention`] (the real
//! template's `RegionId` is MMWHS). No label array: label 0.
//!
//! Every error names the file and the cause ([`Error::format`]).
//!
//! Submodules: `vtk_write` (vtkio and the field data), `vtk_read` (the XML
//! reader) and `stl`.

use std::path::Path;

use crate::base::anatomy::{LabelConvention, Structure};
use crate::base::error::{Error, Result};
use crate::mesh::TriMesh;

mod stl;
mod vtk_read;
mod vtk_write;

pub use stl::write_stl;

/// Which optional files a mesh is also written as.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputOptions {
    /// One binary STL per structure.
    pub stl: bool,
    /// The svMultiPhysics mesh-complete folder per structure (`svmp/`).
    pub svmp: bool,
    /// Gmsh 4.1 (`mesh.msh`, conforming volumes only).
    pub gmsh: bool,
    /// openCARP text files (`opencarp/`, with fibres; conforming volumes only).
    pub opencarp: bool,
    /// Rule-based fibres on the myocardium (`fibres.vtu`, and `FIB_DIR`
    /// files in `svmp/solid/`; conforming volumes only).
    pub fibres: bool,
    /// How those fibres turn through the wall.
    pub fibre_rule: FibreRule,
}

impl OutputOptions {
    /// Whether the exports are meant for a flow solver (svMultiPhysics'
    /// fluid, Gmsh), so a conforming volume must pass the flow gate
    /// (`volume::validate::flow_gate`).
    pub fn for_cfd(&self) -> bool {
        self.svmp || self.gmsh
    }
}

/// How rule-based fibres (`export::fibres`) go from the endocardial frame
/// to the epicardial one through the wall.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum FibreRule {
    /// The epicardial frame at the epicardial angles, slerped from the
    /// endocardial one by depth: the helix and sheet angles are linear in
    /// depth, as Bayer et al.'s rule states.
    #[default]
    Linear,
    /// Bayer et al.'s algorithm as written (and fenicsx-ldrb): the
    /// epicardial frame already turned by the depth-interpolated angle,
    /// bi-slerped by depth again; the helix is then 60 - 120 e^2 for
    /// +60/-60 (30 degrees mid-wall).
    Bayer,
}
pub use vtk_read::{read_patch_complex, read_volume};
pub use vtk_write::{write_vtp, write_vtu, write_vtu_with};

/// More arrays for a volume file ([`write_vtu_with`]): Float64 point
/// scalars, Int32 cell scalars, Float64 cell 3-vectors (svMultiPhysics'
/// `FIB_DIR`), each named.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VolumeArrays {
    pub point_scalars: Vec<(String, Vec<f64>)>,
    pub cell_ints: Vec<(String, Vec<i32>)>,
    pub cell_vectors: Vec<(String, Vec<[f64; 3]>)>,
}

/// Optional per-point and per-cell arrays written next to the standard ones
/// (svMultiPhysics face files need both ids).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceArrays {
    /// Point array `GlobalNodeID` (Int32, 1-based volume node ids), one per vertex.
    pub global_node_id: Option<Vec<i32>>,
    /// Cell array `GlobalElementID` (Int32, 1-based parent tet ids), one per triangle.
    pub global_element_id: Option<Vec<i32>>,
    /// Cell array `ModelFaceID` (Int32); when `None` it is the face's label.
    pub model_face_id: Option<Vec<i32>>,
}

/// The `Labels` field-data string: internal label order.
pub fn labels_string() -> String {
    Structure::ALL
        .iter()
        .map(|s| format!("{} {}", s.label(), s.name()))
        .collect::<Vec<_>>()
        .join(",")
}

fn invalid(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("cannot write {}: {reason}", path.display()))
}

fn check_indices(path: &Path, nverts: usize, cells: impl Iterator<Item = u32>) -> Result<()> {
    for i in cells {
        if i as usize >= nverts {
            return Err(invalid(
                path,
                format!("vertex index {i} out of range ({nverts} vertices)"),
            ));
        }
    }
    Ok(())
}

/// The per-vertex label taken from its faces: the label of the first face
/// (lowest index) that uses the vertex, 0 for unused vertices.
pub fn vertex_labels(mesh: &TriMesh) -> Vec<u8> {
    let mut out = vec![0u8; mesh.vertices.len()];
    let mut set = vec![false; mesh.vertices.len()];
    for (t, &l) in mesh.triangles.iter().zip(&mesh.labels) {
        for &i in t {
            if !set[i as usize] {
                set[i as usize] = true;
                out[i as usize] = l;
            }
        }
    }
    out
}

/// A file name's extension, lower case (`""` for none).
pub fn ext_of(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn read_all(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.is_empty() {
        return Err(Error::format(path, "empty file"));
    }
    Ok(bytes)
}

/// Reads a triangle surface from `.vtp` (polygons must be triangles), `.vtu`
/// (triangle cells only) or `.stl` (binary or ASCII; vertices welded by exact
/// coordinate equality, label 0). Labels: see the module docs; `convention`
/// says how `ModelFaceID`/`RegionId` values map to internal labels.
pub fn read_surface(path: &Path, convention: LabelConvention) -> Result<TriMesh> {
    match ext_of(path).as_str() {
        "vtp" | "vtu" => vtk_read::read_vtk_surface(path, convention),
        "stl" => stl::read_stl(path),
        e => Err(Error::format(
            path,
            format!("unknown surface file extension '{e}' (expected .vtp, .vtu or .stl)"),
        )),
    }
}
