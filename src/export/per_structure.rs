//! The per-structure volume's files: `surfaces.vtp`, `<structure>.vtp`,
//! `volume.vtu`, and by option `<structure>.stl` and `svmp/<structure>/`.

use crate::base::error::{Error, Result};
use crate::mesh::io::OutputOptions;
use crate::mesh::{TetMesh, TriMesh};
use crate::volume::per_structure::StructureMesh;

/// Writes `surfaces.vtp` (all structures), `<structure>.vtp`, `volume.vtu`
/// (every structure's tets, region = label), optionally `<structure>.stl` and
/// `svmp/<structure>/` (mesh-complete layout). Returns the files written.
pub fn write_outputs(
    dir: &std::path::Path,
    meshes: &[StructureMesh],
    out: &OutputOptions,
) -> Result<Vec<std::path::PathBuf>> {
    use crate::mesh::io::{self, SurfaceArrays};
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let surfaces: Vec<TriMesh> = meshes.iter().map(|m| m.surface.clone()).collect();
    let all = dir.join("surfaces.vtp");
    io::write_vtp(&all, &TriMesh::merge(&surfaces), &SurfaceArrays::default())?;
    written.push(all);
    for m in meshes {
        let name = m.structure.name();
        let f = dir.join(format!("{name}.vtp"));
        io::write_vtp(&f, &m.surface, &SurfaceArrays::default())?;
        written.push(f);
        if out.stl {
            let f = dir.join(format!("{name}.stl"));
            io::write_stl(&f, &m.surface)?;
            written.push(f);
        }
        if let (true, Some(v)) = (out.svmp, &m.volume) {
            let f = dir.join("svmp").join(name);
            std::fs::create_dir_all(f.parent().expect("has a parent"))
                .map_err(|e| Error::io(&f, e))?;
            crate::export::mesh_complete::write_mesh_complete(
                &f,
                v,
                &[(name.to_lowercase(), m.surface.clone())],
            )?;
            written.push(f);
        }
    }
    let volumes: Vec<&TetMesh> = meshes.iter().filter_map(|m| m.volume.as_ref()).collect();
    if !volumes.is_empty() {
        let f = dir.join("volume.vtu");
        io::write_vtu(&f, &merge_volumes(&volumes))?;
        written.push(f);
    }
    Ok(written)
}

/// Concatenates tet meshes (vertex sets kept apart: one region per input).
pub fn merge_volumes(parts: &[&TetMesh]) -> TetMesh {
    let mut out = TetMesh::default();
    for p in parts {
        let base = out.vertices.len() as u32;
        out.vertices.extend_from_slice(&p.vertices);
        out.tets.extend(p.tets.iter().map(|t| t.map(|i| i + base)));
        out.regions.extend_from_slice(&p.regions);
    }
    out
}
