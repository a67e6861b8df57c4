//! The C++ libraries, each behind its own cxx bridge and its own `cpp/`
//! sources (built and stamped separately by `build.rs`, so a change to one
//! bridge does not rebuild the others). Everything that can crash runs in
//! a forked child (`cpp/forked.h`): a C++ failure is an `Err`, never an abort.
//! - [`cgal`]: PMP remeshing, repair and self-intersections
//!   (`cpp/cgal_*.cc`, `cpp/cgal_common.h`).
//! - [`cgal_mesh3`]: CGAL Mesh_3 multi-label volumes (`cpp/cgal_mesh3.*`).
//! - [`tetgen`]: TetGen 1.5 (`cpp/tetgen_shim.*`).
//! - [`torch_ops`]: ATen ops called directly (`cpp/torch_ops.cc`).

// The bridge file's doc lists trip a doc-format lint; editing the file
// rebuilds every CGAL translation unit (minutes), so the lint is allowed here.
#[allow(clippy::doc_nested_refdefs)]
pub mod cgal;
pub mod cgal_mesh3;
pub mod tetgen;
pub mod torch_ops;
