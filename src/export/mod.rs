//! Exports of a conforming mesh for solvers, beside `volume.vtu` and the
//! surfaces ([`write_conforming`]):
//! - [`info`]: `info.json`, always: units, the tag table (every structure's
//!   cell tag and every patch's facet tag, the same numbers in every file
//!   and for every subject) and where the mesh came from;
//! - [`gmsh`]: `mesh.msh`, Gmsh 4.1 with physical groups (FEniCS reads it
//!   with `dolfinx.io.gmshio`, meshio and the gmsh API open it);
//! - `fibres.vtu`: the myocardium with its rule-based fibres
//!   ([`crate::export::fibres`]: cell `fibre`, `sheet`, `normal`) and the Laplace
//!   fields behind them (point `phi_epi`, `phi_lv`, `phi_rv`, `psi_ab`);
//! - [`svmp`]: svMultiPhysics fluid and solid folders (with `FIB_DIR`
//!   files when fibres are asked for), `DOMAIN_ID`, an example input;
//! - [`opencarp`]: `.pts` (um), `.elem`, `.lon`, `.surf`, `.vtx`.
//!
//! Tags: a cell's tag is its structure's label (1 LV .. 7 PA,
//! [`crate::base::anatomy`]); a patch's is [`crate::volume::conforming::Patch::tag`]
//! (10 x the inside label + the outside's, 0 for background: `LV_Myo` 15,
//! `Ao_background` 60).

pub mod fibres;
mod folder;
pub mod gmsh;
pub mod info;
pub mod mesh_complete;
pub mod opencarp;
pub mod per_structure;
pub mod svmp;

use std::path::{Path, PathBuf};

pub use folder::{write_conforming, write_svmp};
pub use info::{write_info, Provenance};

use crate::base::error::{Error, Result};
use crate::export::fibres::{rule_based_fibres, FibreOptions, Fibres};
use crate::mesh::io::{OutputOptions, VolumeArrays};
use crate::volume::conforming::domains::{domain_mesh, Domain};
use crate::volume::conforming::ConformingMesh;

/// The solver exports `outputs` asks for, into `dir`; returns the files
/// and folders written. Fibres are computed once when `fibres` or
/// `opencarp` is set (a mesh whose myocardium lacks an LV endocardium, an
/// epicardium or a base is then an error naming what is missing).
pub fn write_solver_exports(
    dir: &Path,
    mesh: &ConformingMesh,
    outputs: &OutputOptions,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    if outputs.gmsh {
        let f = dir.join("mesh.msh");
        gmsh::write_msh(&f, mesh)?;
        written.push(f);
    }
    let fibres = if outputs.fibres || outputs.opencarp {
        let o = FibreOptions {
            rule: outputs.fibre_rule,
            ..FibreOptions::default()
        };
        let f = rule_based_fibres(mesh, &o)
            .map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
        written.push(write_fibres_vtu(dir, mesh, &f)?);
        Some(f)
    } else {
        None
    };
    if outputs.svmp {
        written.extend(svmp::write_svmp_domains(
            &dir.join("svmp"),
            mesh,
            fibres.as_ref(),
        )?);
    }
    if let (true, Some(f)) = (outputs.opencarp, &fibres) {
        written.extend(opencarp::write_opencarp(&dir.join("opencarp"), mesh, f)?);
    }
    Ok(written)
}

fn write_fibres_vtu(dir: &Path, mesh: &ConformingMesh, f: &Fibres) -> Result<PathBuf> {
    let solid = domain_mesh(mesh, Domain::Solid)
        .ok_or_else(|| Error::Invalid(format!("{}: no myocardium for fibres", dir.display())))?;
    let at_nodes = |u: &[f64]| solid.nodes.iter().map(|&i| u[i as usize]).collect();
    let arrays = VolumeArrays {
        point_scalars: vec![
            ("phi_epi".into(), at_nodes(&f.phi_epi)),
            ("phi_lv".into(), at_nodes(&f.phi_lv)),
            ("phi_rv".into(), at_nodes(&f.phi_rv)),
            ("psi_ab".into(), at_nodes(&f.psi_ab)),
        ],
        cell_vectors: vec![
            ("fibre".into(), f.fibre.clone()),
            ("sheet".into(), f.sheet.clone()),
            ("normal".into(), f.normal.clone()),
        ],
        ..VolumeArrays::default()
    };
    let path = dir.join("fibres.vtu");
    crate::mesh::io::write_vtu_with(&path, &solid.volume, &arrays)?;
    Ok(path)
}
