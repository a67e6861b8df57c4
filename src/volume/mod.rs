//! From a label map to a volume mesh, and the gates a volume must pass.
//! - [`per_structure`]: each structure on its own: cleaned mask, level set,
//!   CGAL remeshing, TetGen volume.
//! - [`conforming`]: one conforming multi-domain mesh (CGAL Mesh_3) whose
//!   structures share their interfaces, with caps, fluid/solid domains and
//!   pinch and sliver repair.
//! - [`validate`]: the validation gates (`chdmesh validate`): closed,
//!   manifold, outward surfaces, no crossings, tet quality.

pub mod conforming;
pub mod per_structure;
pub mod validate;
