//! svMultiPhysics (svFSI) "mesh-complete" folders.
//!
//! [`write_mesh_complete`] writes, into one folder:
//! - `mesh-complete.mesh.vtu`: the volume ([`crate::mesh::io::write_vtu`]:
//!   `GlobalNodeID` 1..=N, `GlobalElementID` 1..=M, `ModelRegionID`, `StructureId`);
//! - `mesh-surfaces/<name>.vtp`: one file per named surface;
//! - `mesh-complete.exterior.vtp`: all surfaces together;
//! - `walls_combined.vtp`: every surface whose name does not start with
//!   `cap` (inlets and outlets are conventionally named `cap_*`); all of them
//!   when every name starts with `cap`.
//!
//! Each face file carries point `GlobalNodeID` (the 1-based volume node id)
//! and cell `GlobalElementID` (the 1-based id of the parent tet, the tet that
//! has the triangle as one of its faces; for an interior face shared by two
//! tets, the lower id), as the solver requires. Surface vertices are matched
//! to volume nodes by exact coordinates (`-0.0` equals `0.0`) and written
//! with the volume's coordinates, so they are bit-identical (the solver also
//! matches faces to the volume by coordinates). A surface vertex that is not a
//! volume node, a volume node that repeats another's coordinates and is used
//! by a surface, or a surface triangle that is no tet's face is an error.
//!
//! Within a face file, vertices are the volume nodes the surface uses, in
//! order of first use, so faces of one surface share vertices. The exterior
//! file's `ModelFaceID` is the 1-based index of the surface in the list given
//! (so it can be split back); face files and walls keep the label.
//!
//! The folder is written as a whole ([`crate::base::fsutil::write_dir_atomically`]):
//! everything goes into a temporary sibling folder, which is renamed to `dir`
//! at the end. If `dir` already exists it must be an empty directory (it is
//! replaced); a non-empty one is an error, so nothing is ever overwritten. On
//! error the temporary folder is removed and `dir` is untouched.

use std::collections::HashMap;
use std::fs;
use std::path::Path;

use crate::base::error::{Error, Result};
use crate::base::fsutil::{write_dir_atomically, ExistingDir};
use crate::mesh::io::{write_vtp, write_vtu, SurfaceArrays};
use crate::mesh::{TetMesh, TriMesh};

/// The volume file name inside the folder.
pub const VOLUME_FILE: &str = "mesh-complete.mesh.vtu";
/// All surfaces together.
pub const EXTERIOR_FILE: &str = "mesh-complete.exterior.vtp";
/// The wall surfaces together.
pub const WALLS_FILE: &str = "walls_combined.vtp";
/// The folder of per-face files.
pub const SURFACES_DIR: &str = "mesh-surfaces";

/// Surface faces mapped onto the volume.
struct MappedFaces {
    /// Volume node ids (0-based) of each triangle's corners.
    nodes: Vec<[u32; 3]>,
    /// Parent tet (0-based) of each triangle.
    parents: Vec<u32>,
    labels: Vec<u8>,
    face_ids: Vec<i32>,
}

/// The volume nodes at one exact coordinate.
#[derive(Clone, Copy, Debug, PartialEq)]
enum NodeAt {
    /// Exactly one node (0-based id).
    One(u32),
    /// Several nodes repeat the coordinate: a surface vertex there is ambiguous.
    Repeated,
}

/// Lookups into the volume: nodes by exact coordinates, tet faces by nodes.
struct VolumeIndex {
    node_at: HashMap<[u64; 3], NodeAt>,
    /// Tet faces (sorted node triples) -> the lowest tet id that has them.
    parent_of: HashMap<[u32; 3], u32>,
}

fn key(v: &[f64; 3]) -> [u64; 3] {
    v.map(|x| (x + 0.0).to_bits())
}

fn sorted3(mut t: [u32; 3]) -> [u32; 3] {
    t.sort_unstable();
    t
}

fn invalid(dir: &Path, reason: String) -> Error {
    Error::Invalid(format!("cannot write {}: {reason}", dir.display()))
}

/// Writes an svMultiPhysics mesh-complete folder (see the module docs).
/// `surfaces` are `(name, mesh)` pairs; names must be unique, non-empty file
/// names (no `/`, `\`, or leading `.`).
pub fn write_mesh_complete(
    dir: &Path,
    volume: &TetMesh,
    surfaces: &[(String, TriMesh)],
) -> Result<()> {
    check_inputs(dir, volume, surfaces)?;
    let index = VolumeIndex::new(volume);
    let mapped = surfaces
        .iter()
        .enumerate()
        .map(|(s, (name, mesh))| index.map_surface(dir, s, name, mesh))
        .collect::<Result<Vec<_>>>()?;
    write_dir_atomically(dir, ExistingDir::RefuseNonEmpty, |tmp| {
        write_folder(tmp, volume, surfaces, &mapped)
    })
}

/// The volume is non-empty and consistent; surface names are plain and unique.
fn check_inputs(dir: &Path, volume: &TetMesh, surfaces: &[(String, TriMesh)]) -> Result<()> {
    let bad = |reason: String| invalid(dir, reason);
    let nv = volume.vertices.len();
    if volume.tets.is_empty() {
        return Err(bad("the volume has no tets".into()));
    }
    if volume.regions.len() != volume.tets.len() {
        return Err(bad(format!(
            "{} regions for {} tets",
            volume.regions.len(),
            volume.tets.len()
        )));
    }
    if let Some(i) = volume.tets.iter().flatten().find(|&&i| i as usize >= nv) {
        return Err(bad(format!(
            "tet vertex index {i} out of range ({nv} vertices)"
        )));
    }
    if surfaces.is_empty() {
        return Err(bad("no surfaces".into()));
    }
    let mut seen = std::collections::HashSet::new();
    for (name, _) in surfaces {
        if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
            return Err(bad(format!(
                "surface name '{name}' is not a plain file name"
            )));
        }
        if !seen.insert(name.as_str()) {
            return Err(bad(format!("surface name '{name}' is used twice")));
        }
    }
    Ok(())
}

impl VolumeIndex {
    fn new(volume: &TetMesh) -> VolumeIndex {
        let mut node_at: HashMap<[u64; 3], NodeAt> = HashMap::with_capacity(volume.vertices.len());
        for (i, v) in volume.vertices.iter().enumerate() {
            node_at
                .entry(key(v))
                .and_modify(|n| *n = NodeAt::Repeated)
                .or_insert(NodeAt::One(i as u32));
        }
        let mut parent_of: HashMap<[u32; 3], u32> = HashMap::with_capacity(volume.tets.len() * 3);
        for (t, tet) in volume.tets.iter().enumerate() {
            for skip in 0..4 {
                parent_of
                    .entry(crate::mesh::face_opposite(tet, skip))
                    .or_insert(t as u32);
            }
        }
        VolumeIndex { node_at, parent_of }
    }

    /// Maps surface `s` (`name`, `mesh`) onto volume nodes and parent tets.
    fn map_surface(&self, dir: &Path, s: usize, name: &str, mesh: &TriMesh) -> Result<MappedFaces> {
        let bad = |reason: String| invalid(dir, reason);
        if mesh.labels.len() != mesh.triangles.len() {
            return Err(bad(format!(
                "surface {name}: {} labels for {} triangles",
                mesh.labels.len(),
                mesh.triangles.len()
            )));
        }
        // The volume node(s) at each surface vertex; None when not a volume node.
        let local_to_node: Vec<Option<NodeAt>> = mesh
            .vertices
            .iter()
            .map(|v| self.node_at.get(&key(v)).copied())
            .collect();
        let mut m = MappedFaces {
            nodes: Vec::new(),
            parents: Vec::new(),
            labels: mesh.labels.clone(),
            face_ids: Vec::new(),
        };
        for (f, t) in mesh.triangles.iter().enumerate() {
            let mut nodes = [0u32; 3];
            for (k, &i) in t.iter().enumerate() {
                let v = mesh.vertices.get(i as usize).ok_or_else(|| {
                    bad(format!(
                        "surface {name}: triangle {f} uses vertex {i}, out of range ({} vertices)",
                        mesh.vertices.len()
                    ))
                })?;
                nodes[k] = match local_to_node[i as usize] {
                    Some(NodeAt::One(n)) => n,
                    Some(NodeAt::Repeated) => {
                        return Err(bad(format!(
                            "surface {name}: vertex {i} at {v:?} matches several volume nodes (repeated coordinates)"
                        )))
                    }
                    None => return Err(bad(format!("surface {name}: vertex {i} at {v:?} is not a volume node"))),
                };
            }
            let parent = self.parent_of.get(&sorted3(nodes)).ok_or_else(|| {
                bad(format!("surface {name}: triangle {f} (volume nodes {nodes:?}) is not a face of any tet"))
            })?;
            m.nodes.push(nodes);
            m.parents.push(*parent);
            m.face_ids.push(s as i32 + 1);
        }
        if m.nodes.is_empty() {
            return Err(bad(format!("surface {name} has no triangles")));
        }
        Ok(m)
    }
}

/// The folder's files, written into `tmp`.
fn write_folder(
    tmp: &Path,
    volume: &TetMesh,
    surfaces: &[(String, TriMesh)],
    mapped: &[MappedFaces],
) -> Result<()> {
    fs::create_dir_all(tmp.join(SURFACES_DIR)).map_err(|e| Error::io(tmp, e))?;
    write_vtu(&tmp.join(VOLUME_FILE), volume)?;
    for ((name, _), m) in surfaces.iter().zip(mapped) {
        write_faces(
            &tmp.join(SURFACES_DIR).join(format!("{name}.vtp")),
            volume,
            &[m],
            false,
        )?;
    }
    let all: Vec<&MappedFaces> = mapped.iter().collect();
    write_faces(&tmp.join(EXTERIOR_FILE), volume, &all, true)?;
    let mut walls: Vec<&MappedFaces> = surfaces
        .iter()
        .zip(mapped)
        .filter(|((name, _), _)| !name.starts_with("cap"))
        .map(|(_, m)| m)
        .collect();
    if walls.is_empty() {
        walls = all;
    }
    write_faces(&tmp.join(WALLS_FILE), volume, &walls, false)
}

/// One face file from the mapped faces of one or more surfaces: vertices are
/// the used volume nodes in order of first use, with the volume's coordinates.
fn write_faces(
    path: &Path,
    volume: &TetMesh,
    parts: &[&MappedFaces],
    exterior_ids: bool,
) -> Result<()> {
    let mut local: HashMap<u32, u32> = HashMap::new();
    let mut mesh = TriMesh::default();
    let mut gnid = Vec::new();
    let mut geid = Vec::new();
    let mut face_ids = Vec::new();
    for m in parts {
        for ((t, &p), (&l, &fid)) in m
            .nodes
            .iter()
            .zip(&m.parents)
            .zip(m.labels.iter().zip(&m.face_ids))
        {
            let tri = t.map(|n| {
                *local.entry(n).or_insert_with(|| {
                    mesh.vertices.push(volume.vertices[n as usize]);
                    gnid.push(n as i32 + 1);
                    mesh.vertices.len() as u32 - 1
                })
            });
            mesh.triangles.push(tri);
            mesh.labels.push(l);
            geid.push(p as i32 + 1);
            face_ids.push(fid);
        }
    }
    let extra = SurfaceArrays {
        global_node_id: Some(gnid),
        global_element_id: Some(geid),
        model_face_id: exterior_ids.then_some(face_ids),
    };
    write_vtp(path, &mesh, &extra)
}
