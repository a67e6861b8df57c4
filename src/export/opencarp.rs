//! openCARP text files of a conforming mesh (`opencarp/`), as openCARP and
//! meshtool read them:
//! - `heart.pts`: node count, then `x y z` in micrometres;
//! - `heart.elem`: element count, then `Tt n0 n1 n2 n3 tag` (0-based
//!   nodes, tag = the structure's label);
//! - `heart.lon`: `2`, then fibre and sheet (6 numbers) per element: the
//!   rule-based fibres on the myocardium; blood cells, which an EP model
//!   treats as bath, get the x and y axes (any unit pair does);
//! - `<patch>.surf`: triangle count, then `Tr n0 n1 n2`, per patch, named
//!   by its key (`LV_Myo.surf`); the epicardium's part of the solid's base
//!   is `base.surf`, not in `Myo_background.surf`;
//! - `base.vtx`: the nodes of the whole base (its epicardial facets and any
//!   Myo|atrium or Myo|artery patch), `intra`, to fix or spring in
//!   mechanics;
//! - `apex.vtx`: one node, `intra`: the apex, a pacing site.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::export::fibres::Fibres;
use crate::volume::conforming::ConformingMesh;

/// Millimetres to openCARP's micrometres.
const UM_PER_MM: f64 = 1000.0;

/// Writes the files above into `dir` (created); returns what it wrote.
pub fn write_opencarp(dir: &Path, mesh: &ConformingMesh, fibres: &Fibres) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let v = &mesh.volume;
    let mut files: Vec<(PathBuf, String)> = Vec::new();
    let mut s = format!("{}\n", v.vertices.len());
    for p in &v.vertices {
        let _ = writeln!(
            s,
            "{} {} {}",
            p[0] * UM_PER_MM,
            p[1] * UM_PER_MM,
            p[2] * UM_PER_MM
        );
    }
    files.push((dir.join("heart.pts"), s));
    let mut s = format!("{}\n", v.tets.len());
    for (t, &r) in v.tets.iter().zip(&v.regions) {
        let _ = writeln!(s, "Tt {} {} {} {} {r}", t[0], t[1], t[2], t[3]);
    }
    files.push((dir.join("heart.elem"), s));
    files.push((dir.join("heart.lon"), lon_text(mesh, fibres)));
    let mut patches: std::collections::BTreeMap<String, Vec<[u32; 3]>> = Default::default();
    for (i, (f, p)) in mesh.facets.iter().zip(&mesh.patches).enumerate() {
        let key = if mesh.is_epicardial_base(i) {
            "base".into()
        } else {
            p.key()
        };
        patches.entry(key).or_default().push(*f);
    }
    let base = base_nodes(mesh);
    if !base.is_empty() {
        let mut s = format!("{}\nintra\n", base.len());
        base.iter().for_each(|v| {
            let _ = writeln!(s, "{v}");
        });
        files.push((dir.join("base.vtx"), s));
    }
    for (name, faces) in patches {
        let mut s = format!("{}\n", faces.len());
        for f in faces {
            let _ = writeln!(s, "Tr {} {} {}", f[0], f[1], f[2]);
        }
        files.push((dir.join(format!("{name}.surf")), s));
    }
    files.push((dir.join("apex.vtx"), format!("1\nintra\n{}\n", fibres.apex)));
    let mut written = Vec::new();
    for (path, text) in files {
        crate::base::fsutil::write_atomic(&path, text.as_bytes())?;
        written.push(path);
    }
    Ok(written)
}

/// The nodes of the solid's base (every facet whose role is the base), ascending.
fn base_nodes(mesh: &ConformingMesh) -> Vec<u32> {
    use crate::volume::conforming::domains::SolidFace;
    let mut nodes: Vec<u32> = (0..mesh.facets.len())
        .filter(|&f| SolidFace::of_facet(mesh, f) == Some(SolidFace::Base))
        .flat_map(|f| mesh.facets[f])
        .collect();
    nodes.sort_unstable();
    nodes.dedup();
    nodes
}

fn lon_text(mesh: &ConformingMesh, fibres: &Fibres) -> String {
    let mut s = String::from("2\n");
    let mut next = fibres
        .cells
        .iter()
        .zip(fibres.fibre.iter().zip(&fibres.sheet))
        .peekable();
    for (t, &r) in mesh.volume.regions.iter().enumerate() {
        let (f, n) = match next.peek() {
            Some((&c, (f, n))) if c as usize == t && r == Structure::Myo.label() => {
                let pair = (**f, **n);
                next.next();
                pair
            }
            _ => ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        };
        let _ = writeln!(s, "{} {} {} {} {} {}", f[0], f[1], f[2], n[0], n[1], n[2]);
    }
    s
}
