//! Gmsh MSH 4.1 (ASCII) of a conforming mesh: one volume entity per
//! structure (tag = label) and one surface entity per patch (tag =
//! [`crate::volume::conforming::Patch::tag`]; a vessel cap is its own entity, tag
//! [`crate::volume::conforming::caps::CapId::tag`]), each its own physical group
//! named after it, so `dolfinx.io.gmshio` gives cell tags by structure and facet
//! tags by patch. Nodes are one block on the first volume entity, tagged
//! 1..=N in the volume's order (= `GlobalNodeID`); tets are tagged 1..=M in
//! the volume's order (= `GlobalElementID`), patch triangles after them.
//! Coordinates are written in Rust's shortest round-trip form, so they read
//! back bit for bit.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::base::error::{Error, Result};
use crate::volume::conforming::ConformingMesh;

/// Gmsh element types.
const TRIANGLE: u32 = 2;
const TETRAHEDRON: u32 = 4;

/// Writes `mesh` as `path` (atomically).
pub fn write_msh(path: &Path, mesh: &ConformingMesh) -> Result<()> {
    let structures = mesh.structures();
    let Some(first) = structures.first() else {
        return Err(Error::Invalid(format!(
            "cannot write {}: the mesh has no cells",
            path.display()
        )));
    };
    // One surface entity per patch, caps apart from the rest of theirs.
    let mut patches: BTreeMap<i32, (String, Vec<[u32; 3]>)> = BTreeMap::new();
    for (i, f) in mesh.facets.iter().enumerate() {
        let entry = patches
            .entry(mesh.facet_tag(i))
            .or_insert_with(|| (mesh.facet_key(i), Vec::new()));
        entry.1.push(*f);
    }
    let mut s = String::with_capacity(64 * mesh.volume.tets.len());
    s.push_str("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n");
    let _ = writeln!(s, "$PhysicalNames\n{}", structures.len() + patches.len());
    for st in &structures {
        let _ = writeln!(s, "3 {} \"{}\"", st.label(), st.name());
    }
    for (tag, (key, _)) in &patches {
        let _ = writeln!(s, "2 {tag} \"{key}\"");
    }
    s.push_str("$EndPhysicalNames\n");
    write_entities(&mut s, mesh, &patches);
    write_nodes(&mut s, mesh, i32::from(first.label()));
    write_elements(&mut s, mesh, &patches);
    crate::base::fsutil::write_atomic(path, s.as_bytes())
}

fn bounding_box<'a>(points: impl Iterator<Item = &'a [f64; 3]>) -> String {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    format!(
        "{} {} {} {} {} {}",
        lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    )
}

/// Facets by tag, with the tag's name.
type Groups = BTreeMap<i32, (String, Vec<[u32; 3]>)>;

fn write_entities(s: &mut String, mesh: &ConformingMesh, patches: &Groups) {
    let v = &mesh.volume;
    let structures = mesh.structures();
    let _ = writeln!(s, "$Entities\n0 0 {} {}", patches.len(), structures.len());
    for (tag, (_, faces)) in patches {
        let bb = bounding_box(faces.iter().flatten().map(|&i| &v.vertices[i as usize]));
        let _ = writeln!(s, "{tag} {bb} 1 {tag} 0");
    }
    for st in structures {
        let corners = v
            .tets
            .iter()
            .zip(&v.regions)
            .filter(|(_, &r)| r == st.label())
            .flat_map(|(t, _)| t.iter().map(|&i| &v.vertices[i as usize]));
        let bb = bounding_box(corners);
        let _ = writeln!(s, "{} {bb} 1 {} 0", st.label(), st.label());
    }
    s.push_str("$EndEntities\n");
}

fn write_nodes(s: &mut String, mesh: &ConformingMesh, entity: i32) {
    let n = mesh.volume.vertices.len();
    let _ = writeln!(s, "$Nodes\n1 {n} 1 {n}\n3 {entity} 0 {n}");
    for i in 1..=n {
        let _ = writeln!(s, "{i}");
    }
    for p in &mesh.volume.vertices {
        let _ = writeln!(s, "{} {} {}", p[0], p[1], p[2]);
    }
    s.push_str("$EndNodes\n");
}

fn write_elements(s: &mut String, mesh: &ConformingMesh, patches: &Groups) {
    let v = &mesh.volume;
    let structures = mesh.structures();
    let (nt, nf) = (v.tets.len(), mesh.facets.len());
    let _ = writeln!(
        s,
        "$Elements\n{} {} 1 {}",
        structures.len() + patches.len(),
        nt + nf,
        nt + nf
    );
    for st in structures {
        let cells: Vec<usize> = (0..nt).filter(|&t| v.regions[t] == st.label()).collect();
        let _ = writeln!(s, "3 {} {TETRAHEDRON} {}", st.label(), cells.len());
        for t in cells {
            let [a, b, c, d] = v.tets[t].map(|i| i + 1);
            let _ = writeln!(s, "{} {a} {b} {c} {d}", t + 1);
        }
    }
    let mut tag = nt;
    for (group, (_, faces)) in patches {
        let _ = writeln!(s, "2 {group} {TRIANGLE} {}", faces.len());
        for f in faces {
            tag += 1;
            let [a, b, c] = f.map(|i| i + 1);
            let _ = writeln!(s, "{tag} {a} {b} {c}");
        }
    }
    s.push_str("$EndElements\n");
}
