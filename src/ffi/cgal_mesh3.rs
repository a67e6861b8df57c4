//! CGAL 5.5 Mesh_3 behind a cxx bridge (`cpp/cgal_mesh3.cc`): one
//! tetrahedral mesh of a multi-label domain, every structure a subdomain,
//! neighbouring structures sharing their interface triangles.
//!
//! The domain is implicit: the label at a point is the channel with the
//! largest trilinear interpolation of per-label `u8` fields on a grid
//! ([`Field`]; the caller builds them, e.g. blurred indicators of a label
//! map, built by the conforming mesher). Mesh_3 finds the surfaces by bisection on
//! that function, so interfaces are smooth where the channels are, with no
//! voxel staircase. Refinement starts from the surface points found on the
//! caller's seed segments (pairs of points with different labels), as
//! CGAL's `initialize_triangulation_from_labeled_image` does, so that a
//! small component is not missed by random rays (iso2mesh #7, CGAL #9159).
//!
//! # Guarantees
//!
//! - Runs in a `fork()`ed child (`cpp/forked.h`), killed after
//!   `time_limit_s`: a crash, an abort, an endless refinement (CGAL #2533)
//!   or an exception is an `Err` naming it; the process lives on.
//! - Deterministic: CGAL's default RNG is seeded from `seed`, and sliver
//!   perturbation and exudation run without CPU-time limits (the limits
//!   CGAL sets by default would make the result depend on the machine).
//! - Cells are positively oriented, each with its label (never 0: the
//!   background is not meshed); the facets of the complex are not sent
//!   (`ConformingMesh::from_volume` derives them from the cells).
//! - Coordinates are in the grid's frame: voxel `(i, j, k)` at
//!   `(i sx, j sy, k sz)` mm.

use crate::base::error::{Error, Result};

#[cxx::bridge(namespace = "chdmesh::mesh3")]
mod ffi {
    /// The grid of the channels: `nx * ny * nz` voxels, spacing in mm.
    struct Mesh3Field {
        nx: u32,
        ny: u32,
        nz: u32,
        sx: f64,
        sy: f64,
        sz: f64,
    }

    /// Mesh_3's criteria (mm, degrees) and run limits.
    struct Mesh3Criteria {
        facet_angle: f64,
        facet_size: f64,
        facet_distance: f64,
        cell_radius_edge_ratio: f64,
        cell_size: f64,
        /// Bisection stop, relative to the bounding box's diagonal.
        relative_error: f64,
        /// Sliver perturbation and exudation targets (degrees, dihedral).
        perturb_bound: f64,
        exude_bound: f64,
        /// ODT smoothing iterations before them (0 = none).
        odt_iterations: u32,
        /// Vertex cap (0 = none): reaching it is an error.
        max_vertices: u64,
        seed: u32,
        /// Wall-clock limit of the child (s; 0 = none).
        time_limit_s: f64,
    }

    /// What the child hands back; `error` is empty on success.
    struct Mesh3Output {
        error: String,
        /// Each stage's time and size, for reports.
        log: String,
        xyz: Vec<f64>,
        tets: Vec<u32>,
        cell_labels: Vec<u8>,
    }

    unsafe extern "C++" {
        include!("cpp/cgal_mesh3.h");

        fn mesh_labeled_field(
            field: &Mesh3Field,
            channels: &[u8],
            labels: &[u8],
            seeds: &[f64],
            criteria: &Mesh3Criteria,
        ) -> Mesh3Output;
    }
}

pub use ffi::Mesh3Criteria as Criteria;

/// Per-label channels on a grid: `channels[v * labels.len() + c]` is
/// channel `c` (label `labels[c]`, 0 = background) at voxel `v`, x fastest.
pub struct Field<'a> {
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub labels: &'a [u8],
    pub channels: &'a [u8],
}

/// The cells of the complex, in the grid's frame.
#[derive(Clone, Debug, Default)]
pub struct Complex {
    pub vertices: Vec<[f64; 3]>,
    pub tets: Vec<[u32; 4]>,
    pub cell_labels: Vec<u8>,
    /// Each stage's time and size.
    pub log: String,
}

/// Meshes `field` from the surface points on `seeds` (segments `[a, b]` in
/// the grid's frame).
pub fn mesh_field(field: &Field, seeds: &[[[f64; 3]; 2]], criteria: &Criteria) -> Result<Complex> {
    let n = field.dims.iter().product::<usize>();
    if field.dims.iter().any(|&d| d < 2 || d > u32::MAX as usize)
        || field.labels.is_empty()
        || field.channels.len() != n * field.labels.len()
    {
        return Err(Error::Invalid(format!(
            "mesh_3: channels of {} bytes do not match a {:?} grid with {} labels (each axis needs at least 2 voxels)",
            field.channels.len(),
            field.dims,
            field.labels.len()
        )));
    }
    let grid = ffi::Mesh3Field {
        nx: field.dims[0] as u32,
        ny: field.dims[1] as u32,
        nz: field.dims[2] as u32,
        sx: field.spacing[0],
        sy: field.spacing[1],
        sz: field.spacing[2],
    };
    let flat: Vec<f64> = seeds.iter().flatten().flatten().copied().collect();
    let out = ffi::mesh_labeled_field(&grid, field.channels, field.labels, &flat, criteria);
    if !out.error.is_empty() {
        return Err(Error::Invalid(out.error));
    }
    Ok(Complex {
        vertices: out
            .xyz
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        tets: out
            .tets
            .chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect(),
        cell_labels: out.cell_labels,
        log: out.log,
    })
}
