//! chdmesh: generative whole-heart meshes with congenital heart defects
//! (SDF4CHD), from label maps to simulation-ready, vertex-corresponding
//! cohorts.
//!
//! Pipeline (each a module):
//! - [`anatomy`]: conventions (structures, label orders, CHD types, mm <-> cube).
//! - [`labelmap`]: NIfTI label maps, distance transforms, resampling, relabelling.
//! - [`dataset`]: the cohort folder (label maps + diagnosis table, splits, cube mapping).
//! - [`rng`]: the seeded random streams; [`json`]: the records' JSON conventions.
//! - [`phantom`]: the synthetic CHD phantom cohort (the embedded default data).
//! - [`topology`]: the topology checker (`diagnose`): contacts, components, diagnosis.
//! - [`preview`]: pictures for people (slices); [`render`]: rendered surfaces, contact sheets;
//!   [`picture`]: the image, font and PNG helpers they share.
//! - [`mesh`]: triangle and tet meshes, invariants, extraction, smoothing; [`geom`]: vector maths.
//! - [`cgal`], [`tetgen`]: the C++ libraries behind cxx bridges.
//! - [`meshing`]: label map -> remeshed surfaces -> volumes (`chdmesh mesh`).
//! - [`model`]: the SDF4CHD networks, training settings and loop, checkpoints, type
//!   templates, fitting, evaluation and model comparison.
//! - [`generate`]: template stage -> flow stage -> validation -> writers (`chdmesh generate`).
//! - [`validate`]: the validation gate (`chdmesh validate`).
//! - [`cohort`]: sweeps from a config (`chdmesh cohort`): shards, resume, gates, manifests.
//! - [`meshio`], [`svmp`]: VTK/STL files and the svMultiPhysics layout; [`export`]: `info.json`
//!   (tags, units, provenance) and the solver formats (Gmsh); [`fibres`]: rule-based
//!   myocardial fibres (Laplace solves on the myocardium).
//! - [`synth`]: synthetic CT-like images for label maps (image-segmentation pairs, nnU-Net export).

pub mod anatomy;
// The bridge file's doc lists trip a doc-format lint; editing the file
// rebuilds every CGAL translation unit (minutes), so the lint is allowed here.
#[allow(clippy::doc_nested_refdefs)]
pub mod cgal;
pub mod cli;
pub mod cohort;
pub mod conforming;
pub mod dataset;
pub mod error;
pub mod export;
pub mod fibres;
pub mod fsutil;
pub mod generate;
pub mod geom;
pub mod json;
pub mod labelmap;
pub mod mesh;
pub mod mesh3;
pub mod meshing;
pub mod meshio;
pub mod model;
pub mod phantom;
pub mod picture;
pub mod preview;
pub mod render;
pub mod rng;
pub mod svmp;
pub mod synth;
pub mod tetgen;
pub mod topology;
pub mod torch_ops;
pub mod validate;

pub use error::{Error, Result};
