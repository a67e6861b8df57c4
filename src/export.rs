//! Exports of a conforming mesh for solvers, beside `volume.vtu` and the
//! surfaces ([`crate::conforming::write_conforming`]):
//! - [`info`]: `info.json`, always: units, the tag table (every structure's
//!   cell tag and every patch's facet tag, the same numbers in every file
//!   and for every subject) and where the mesh came from;
//! - [`gmsh`]: `mesh.msh`, Gmsh 4.1 with physical groups (FEniCS reads it
//!   with `dolfinx.io.gmshio`, meshio and the gmsh API open it).
//!
//! Tags: a cell's tag is its structure's label (1 LV .. 7 PA,
//! [`crate::anatomy`]); a patch's is [`crate::conforming::Patch::tag`]
//! (10 x the inside label + the outside's, 0 for background: `LV_Myo` 15,
//! `Ao_background` 60).

pub mod gmsh;
pub mod info;

pub use info::{write_info, Provenance};
