//! The files of a conforming mesh's output folder.

use std::collections::BTreeMap;

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::mesh::TriMesh;
use crate::volume::conforming::{compact, ConformingMesh};

/// Writes a conforming mesh: `volume.vtu` (cells, `StructureId` = label),
/// `surfaces.vtp` (the patch complex: every boundary and interface
/// triangle once over the shared vertices, `StructureId` = inside
/// structure, `ModelFaceID` = [`ConformingMesh::facet_tag`]: the cap's
/// tag on caps, the base's on the epicardium's part of the solid's base,
/// else the patch's), `<structure>.vtp` (each
/// structure's closed surface, outward), `info.json` (units, tags,
/// `provenance`: [`crate::export::info`]) and the optional files:
/// `<structure>.stl`, `svmp/` ([`write_svmp`] and the fluid and solid
/// folders), `mesh.msh`, `fibres.vtu`, `opencarp/`
/// ([`super::write_solver_exports`]). Returns the files written.
pub fn write_conforming(
    dir: &std::path::Path,
    mesh: &ConformingMesh,
    outputs: &crate::mesh::io::OutputOptions,
    provenance: &super::Provenance,
) -> Result<Vec<std::path::PathBuf>> {
    use crate::mesh::io::{self, SurfaceArrays};
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let f = dir.join("volume.vtu");
    io::write_vtu(&f, &mesh.volume)?;
    written.push(f);
    let face_id = (0..mesh.facets.len()).map(|f| mesh.facet_tag(f)).collect();
    let complex = compact(&mesh.complex());
    let f = dir.join("surfaces.vtp");
    let arrays = SurfaceArrays {
        model_face_id: Some(face_id),
        ..SurfaceArrays::default()
    };
    io::write_vtp(&f, &complex, &arrays)?;
    written.push(f);
    for s in mesh.structures() {
        let surface = mesh.structure_surface(s);
        let f = dir.join(format!("{}.vtp", s.name()));
        io::write_vtp(&f, &surface, &SurfaceArrays::default())?;
        written.push(f);
        if outputs.stl {
            let f = dir.join(format!("{}.stl", s.name()));
            io::write_stl(&f, &surface)?;
            written.push(f);
        }
    }
    if outputs.svmp {
        written.extend(write_svmp(&dir.join("svmp"), mesh)?);
    }
    written.extend(super::write_solver_exports(dir, mesh, outputs)?);
    written.push(super::write_info(dir, mesh, provenance)?);
    Ok(written)
}

/// The svMultiPhysics mesh-complete folder of each structure
/// (`<dir>/<structure>/`): its cells over its own nodes, and one face file
/// per patch it bounds, named `<structure>_<neighbour>` in lower case
/// (`lv_myo`, `ao_background`), oriented out of the structure. Returns the
/// folders written.
pub fn write_svmp(dir: &std::path::Path, mesh: &ConformingMesh) -> Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    for s in mesh.structures() {
        let faces = structure_patch_surfaces(mesh, s);
        let f = dir.join(s.name());
        crate::export::mesh_complete::write_mesh_complete(&f, &mesh.structure_volume(s), &faces)?;
        written.push(f);
    }
    Ok(written)
}

/// The patches of `s`, each as its own surface (outward of `s`), named for
/// svMultiPhysics, in patch order.
fn structure_patch_surfaces(mesh: &ConformingMesh, s: Structure) -> Vec<(String, TriMesh)> {
    let mut by_neighbour: BTreeMap<Option<Structure>, Vec<[u32; 3]>> = BTreeMap::new();
    for (f, p) in mesh.facets.iter().zip(&mesh.patches) {
        if p.inside == s {
            by_neighbour.entry(p.outside).or_default().push(*f);
        } else if p.outside == Some(s) {
            by_neighbour
                .entry(Some(p.inside))
                .or_default()
                .push([f[0], f[2], f[1]]);
        }
    }
    by_neighbour
        .into_iter()
        .map(|(other, triangles)| {
            let name =
                format!("{}_{}", s.name(), other.map_or("background", |o| o.name())).to_lowercase();
            let surface = TriMesh {
                vertices: mesh.volume.vertices.clone(),
                labels: vec![s.label(); triangles.len()],
                triangles,
            };
            (name, compact(&surface))
        })
        .collect()
}
