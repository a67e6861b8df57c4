//! The one integration-test binary (`autotests = false` in Cargo.toml): each
//! file of `tests/` is a module of it, so the crate, libtorch, CGAL and TetGen
//! are linked once. A test is named `<file>::<test>`, e.g.
//! `cargo test --release --test all generate::`.

// The tests index voxel grids and contact matrices by (row, column), which
// reads closer to the definitions than iterator chains.
#![allow(clippy::needless_range_loop)]

mod util;

mod baselines;
mod caps;
mod cgal;
mod cli;
mod cohort;
mod conforming;
mod contacts;
mod corpus;
mod default_model;
mod fibres;
mod generate;
mod geometry;
mod label_styles;
mod mesh;
mod network;
mod nifti;
mod noise;
mod phantom;
mod phantom_real;
mod preview;
mod rasterize;
mod render;
mod samples;
mod synth;
mod template_refine;
mod tetgen;
mod toolchain;
mod train;
mod vtk;
