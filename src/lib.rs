//! chdmesh: generative whole-heart meshes with congenital heart defects
//! (SDF4CHD), from label maps to simulation-ready, vertex-corresponding
//! cohorts.
//!
//! The modules follow the pipeline; each imports only from those above it.
//! - [`base`]: conventions (structures, labels, CHD types, mm <-> cube),
//!   vector maths, seeded random streams, JSON records, atomic files, errors.
//! - [`labelmap`]: NIfTI label maps, resampling, blurs and distances, messy
//!   variants, and the cohort folder ([`labelmap::dataset`]).
//! - [`diagnose`]: the topology checker (`chdmesh diagnose`): contacts,
//!   components, the diagnosis a label map shows.
//! - [`mesh`]: plain triangle and tet meshes, their invariants and quality,
//!   extraction, smoothing, rasterising, untangling, and their files
//!   ([`mesh::io`]: VTK, STL).
//! - [`ffi`]: the C++ libraries behind cxx bridges (CGAL, CGAL Mesh_3, TetGen,
//!   ATen ops), each mirrored in `cpp/`.
//! - [`volume`]: label map -> volume mesh, per structure or conforming
//!   (caps, fluid/solid domains, pinch and sliver repair), and the
//!   validation gates (`chdmesh validate`).
//! - [`export`]: solver files: svMultiPhysics, Gmsh, openCARP, `info.json`,
//!   rule-based fibres.
//! - [`picture`]: pictures for people: slices, rendered surfaces, contact sheets.
//! - [`synth`]: synthetic CT-like images for label maps (nnU-Net export).
//! - [`phantom`]: the synthetic CHD phantom cohort (the embedded default data).
//! - [`model`]: the SDF4CHD networks, training, checkpoints, type templates,
//!   fitting, evaluation and model comparison.
//! - [`generate`]: the recipes that make a subject: from the model (template
//!   stage -> flow stage -> validation -> writers, `chdmesh generate`) and
//!   from a segmentation (`chdmesh mesh`).
//! - [`cohort`]: sweeps from a config (`chdmesh cohort`): shards, resume,
//!   gates, manifests.
//! - [`cli`]: the command line.

pub mod base;
pub mod cli;
pub mod cohort;
pub mod diagnose;
pub mod export;
pub mod ffi;
pub mod generate;
pub mod labelmap;
pub mod mesh;
pub mod model;
pub mod phantom;
pub mod picture;
pub mod synth;
pub mod volume;

pub use base::error::{Error, Result};
