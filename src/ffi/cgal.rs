//! CGAL 5.5 (Debian `libcgal-dev`, header-only) behind a cxx bridge: surface
//! checks and repairs on one closed triangle surface (one structure) at a
//! time. The C++ shims are `cpp/cgal_*.cc`; inside they build a
//! `Surface_mesh<Exact_predicates_inexact_constructions_kernel::Point_3>`
//! with vertex `i` = input vertex `i` and face `f` = input triangle `f`.
//!
//! # Guarantees common to every call
//!
//! - Input is checked in Rust before any C++ runs ([`Error::Invalid`], naming
//!   the call and the cause): at least one triangle, one label per triangle,
//!   finite coordinates, triangle indices in range, no triangle that repeats
//!   a vertex index.
//! - Calls that need a `Surface_mesh` ([`self_intersections`],
//!   [`does_self_intersect`], [`isotropic_remesh`],
//!   [`keep_largest_component`], [`remove_self_intersections`]) also need
//!   the triangles to form a valid polygon mesh
//!   (`PMP::is_polygon_soup_a_polygon_mesh`: every edge used by at most two
//!   faces, traversed once each way, no non-manifold vertex); otherwise
//!   `Err` says so. [`is_closed_manifold`] tells beforehand.
//! - C++ exceptions (`std::exception`) come back as `Err` with their
//!   `what()`; nothing aborts the process.
//! - Geometric predicates are exact (filtered, EPICK); constructions
//!   (remeshed vertex positions) are in `f64`.
//!
//! # The calls
//!
//! - [`self_intersections`]: every pair of faces `(a, b)`, `a < b`, sorted,
//!   that intersect (`PMP::self_intersections`). Faces that share an edge
//!   count only when they overlap beyond it (coplanar fold-over); faces that
//!   share one vertex count only when they meet elsewhere too. Faces that
//!   touch without sharing a vertex index (a vertex on another face) count.
//!   A geometrically degenerate face `f` (zero area) is reported as `(f, f)`.
//!   [`does_self_intersect`] is the yes/no answer (stops at the first pair).
//! - [`intersecting_pairs_between`]: every pair (face of `a`, face of `b`),
//!   sorted, whose closed triangles intersect, touching included
//!   (`box_intersection_d` + exact `Do_intersect_3`). For separately
//!   extracted structures; neither needs to be manifold, but zero-area
//!   triangles are an error.
//! - [`complex_intersections`]: the crossings of a triangle complex
//!   (conforming interfaces; see the function).
//! - [`isotropic_remesh`]: `PMP::isotropic_remeshing` (split, collapse,
//!   flip, tangential relaxation with projection onto the input surface) to
//!   `target_edge_mm`. The output is a valid `Surface_mesh`; a closed input
//!   stays closed (checked, `Err` otherwise); every output face gets the
//!   input's label (the input must carry a single label); vertices are new
//!   (no correspondence with the input). Orientation is kept. It does not
//!   guarantee the absence of self-intersections: check with
//!   [`self_intersections`] when it matters (there were none in the sphere
//!   and LV tests). Volume: not preserved exactly (no volume constraint),
//!   but the vertices are projected back onto the input surface, so the
//!   change is small; measured in `tests/cgal.rs` with 3 iterations at 1.5 mm: a
//!   marching-tetrahedra SDF sphere of radius 20 mm (1 mm grid, 22,394 ->
//!   3,233 vertices) -0.16 %, the real LV of `wh.nii.gz` (134,266 -> 4,997
//!   vertices) -0.18 % (both within the 1 % the tests demand). The mean edge
//!   length comes out 8-10 % below the target (CGAL splits above 4/3 and
//!   collapses below 4/5 of it).
//! - [`keep_largest_component`]: `PMP::keep_largest_connected_components(1)`
//!   (components by faces sharing an edge, the one with most faces). Faces
//!   keep their labels and their order; unused vertices are dropped, the
//!   others keep their order and their exact coordinates.
//! - [`is_closed_manifold`]: `(closed, manifold)`: closed = no edge used by
//!   exactly one face; manifold = `PMP::is_polygon_soup_a_polygon_mesh`
//!   (edge- and vertex-manifold and consistently oriented).
//! - [`remove_self_intersections`]: `PMP::experimental::remove_self_intersections`
//!   (local remeshing / smoothing of the intersecting regions). Experimental
//!   in CGAL; `Err` when it cannot remove all of them. Output faces get the
//!   input's (single) label. Tested only on a small case (a 642-vertex
//!   sphere with one vertex pushed through the far wall: 10 pairs -> 0,
//!   still closed and manifold); not a substitute for fixing the cause.
//!
//! # Build
//!
//! The shims are three translation units (`cpp/cgal_intersect.cc` ~10 s,
//! `cpp/cgal_remesh.cc` ~8 s, `cpp/cgal_repair.cc` ~30 s on this machine),
//! always built with `-O2 -DNDEBUG -DCGAL_NDEBUG -frounding-math`, linked
//! with gmp and mpfr (see `build.rs`).

use crate::base::error::{Error, Result};
use crate::mesh::TriMesh;

#[cxx::bridge(namespace = "chdmesh::cgal")]
mod ffi {
    /// A surface handed back by the shim.
    struct CgalMesh {
        /// Vertices, 3 per vertex.
        xyz: Vec<f64>,
        /// Triangles, 3 0-based corners each.
        tri: Vec<u32>,
        /// For each output face, its input face (only for calls that keep
        /// faces; empty otherwise).
        orig_face: Vec<u32>,
    }

    unsafe extern "C++" {
        include!("cpp/cgal_common.h");

        fn self_intersections(xyz: &[f64], tri: &[u32]) -> Result<Vec<u32>>;
        fn does_self_intersect(xyz: &[f64], tri: &[u32]) -> Result<bool>;
        fn intersecting_pairs_between(
            a_xyz: &[f64],
            a_tri: &[u32],
            b_xyz: &[f64],
            b_tri: &[u32],
        ) -> Result<Vec<u32>>;
        fn closed_manifold_bits(tri: &[u32]) -> Result<u8>;
        fn complex_intersections(xyz: &[f64], tri: &[u32]) -> Result<Vec<u32>>;
        fn isotropic_remesh(
            xyz: &[f64],
            tri: &[u32],
            target_edge: f64,
            iterations: u32,
            protect_border: bool,
        ) -> Result<CgalMesh>;
        fn keep_largest_component(xyz: &[f64], tri: &[u32]) -> Result<CgalMesh>;
        fn remove_self_intersections(xyz: &[f64], tri: &[u32]) -> Result<CgalMesh>;
    }
}

/// The flat arrays of a checked mesh.
struct Flat {
    xyz: Vec<f64>,
    tri: Vec<u32>,
}

/// Checks `mesh` (see the module docs) and flattens it.
fn flatten(mesh: &TriMesh, what: &str) -> Result<Flat> {
    let bad = |cause: String| Error::Invalid(format!("cgal::{what}: {cause}"));
    if mesh.triangles.is_empty() {
        return Err(bad("zero triangles".into()));
    }
    if mesh.labels.len() != mesh.triangles.len() {
        return Err(bad(format!(
            "{} labels for {} triangles",
            mesh.labels.len(),
            mesh.triangles.len()
        )));
    }
    if mesh.vertices.len() > u32::MAX as usize {
        return Err(bad(format!(
            "{} vertices (u32 indices)",
            mesh.vertices.len()
        )));
    }
    if let Some((i, v)) = mesh
        .vertices
        .iter()
        .enumerate()
        .find(|(_, v)| v.iter().any(|x| !x.is_finite()))
    {
        return Err(bad(format!(
            "vertex {i} has a non-finite (NaN or infinite) coordinate {v:?}"
        )));
    }
    let n = mesh.vertices.len();
    for (f, t) in mesh.triangles.iter().enumerate() {
        if let Some(&i) = t.iter().find(|&&i| i as usize >= n) {
            return Err(bad(format!(
                "triangle {f} {t:?}: vertex index {i} out of range ({n} vertices)"
            )));
        }
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return Err(bad(format!("triangle {f} {t:?} repeats a vertex")));
        }
    }
    Ok(Flat {
        xyz: mesh.vertices.iter().flatten().copied().collect(),
        tri: mesh.triangles.iter().flatten().copied().collect(),
    })
}

/// The single label of `mesh`'s faces.
fn single_label(mesh: &TriMesh, what: &str) -> Result<u8> {
    let set = mesh.label_set();
    match set.as_slice() {
        [l] => Ok(*l),
        _ => Err(Error::Invalid(format!(
            "cgal::{what}: one structure at a time, but the faces carry labels {set:?}"
        ))),
    }
}

fn cxx_err(what: &str, e: cxx::Exception) -> Error {
    Error::Invalid(format!("cgal::{what}: {}", e.what()))
}

fn pairs(flat: Vec<u32>) -> Vec<(u32, u32)> {
    flat.chunks_exact(2).map(|p| (p[0], p[1])).collect()
}

fn to_trimesh(m: ffi::CgalMesh) -> TriMesh {
    TriMesh {
        vertices: m.xyz.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
        triangles: m.tri.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        labels: Vec::new(),
    }
}

/// Every pair of intersecting faces `(a, b)`, `a < b`, sorted
/// (`PMP::self_intersections`; see the module docs for what counts).
pub fn self_intersections(mesh: &TriMesh) -> Result<Vec<(u32, u32)>> {
    const W: &str = "self_intersections";
    let f = flatten(mesh, W)?;
    ffi::self_intersections(&f.xyz, &f.tri)
        .map(pairs)
        .map_err(|e| cxx_err(W, e))
}

/// Whether any two faces intersect (`PMP::does_self_intersect`).
pub fn does_self_intersect(mesh: &TriMesh) -> Result<bool> {
    const W: &str = "does_self_intersect";
    let f = flatten(mesh, W)?;
    ffi::does_self_intersect(&f.xyz, &f.tri).map_err(|e| cxx_err(W, e))
}

/// Every pair (face of `a`, face of `b`), sorted, whose closed triangles
/// intersect (touching included; exact predicates).
pub fn intersecting_pairs_between(a: &TriMesh, b: &TriMesh) -> Result<Vec<(u32, u32)>> {
    const W: &str = "intersecting_pairs_between";
    let fa = flatten(a, &format!("{W} (first mesh)"))?;
    let fb = flatten(b, &format!("{W} (second mesh)"))?;
    ffi::intersecting_pairs_between(&fa.xyz, &fa.tri, &fb.xyz, &fb.tri)
        .map(pairs)
        .map_err(|e| cxx_err(W, e))
}

/// Every pair of faces `(a, b)`, `a < b`, sorted, of a triangle complex
/// (interfaces shared by several closed surfaces: an edge may have three or
/// more faces) that meet anywhere else than in the vertices or the edge they
/// share by index. Shared triangles, edges and vertices are the complex's
/// structure, not crossings; two copies of one triangle, or faces that touch
/// without sharing the vertex, are crossings; a collinear face `f` is
/// `(f, f)`. `box_self_intersection_d` with exact predicates.
pub fn complex_intersections(complex: &TriMesh) -> Result<Vec<(u32, u32)>> {
    const W: &str = "complex_intersections";
    let f = flatten(complex, W)?;
    ffi::complex_intersections(&f.xyz, &f.tri)
        .map(pairs)
        .map_err(|e| cxx_err(W, e))
}

/// `PMP::isotropic_remeshing` to `target_edge_mm` with `iterations`
/// iterations; `protect_border` keeps boundary edges (if any) unchanged.
/// All output faces get the input's single label.
pub fn isotropic_remesh(
    mesh: &TriMesh,
    target_edge_mm: f64,
    iterations: u32,
    protect_border: bool,
) -> Result<TriMesh> {
    const W: &str = "isotropic_remesh";
    if !(target_edge_mm.is_finite() && target_edge_mm > 0.0) {
        return Err(Error::Invalid(format!(
            "cgal::{W}: target edge length {target_edge_mm} mm (must be finite and > 0)"
        )));
    }
    let f = flatten(mesh, W)?;
    let label = single_label(mesh, W)?;
    let out = ffi::isotropic_remesh(&f.xyz, &f.tri, target_edge_mm, iterations, protect_border)
        .map_err(|e| cxx_err(W, e))?;
    let mut m = to_trimesh(out);
    m.labels = vec![label; m.triangles.len()];
    Ok(m)
}

/// The connected component (faces sharing edges) with the most faces;
/// faces keep their labels and order, unused vertices are dropped.
pub fn keep_largest_component(mesh: &TriMesh) -> Result<TriMesh> {
    const W: &str = "keep_largest_component";
    let f = flatten(mesh, W)?;
    let out = ffi::keep_largest_component(&f.xyz, &f.tri).map_err(|e| cxx_err(W, e))?;
    if out.orig_face.len() * 3 != out.tri.len() {
        return Err(Error::Invalid(format!("cgal::{W}: face map missing")));
    }
    let labels = out
        .orig_face
        .iter()
        .map(|&o| mesh.labels[o as usize])
        .collect();
    let mut m = to_trimesh(out);
    m.labels = labels;
    Ok(m)
}

/// `(closed, manifold)`: no edge used by exactly one face; the triangles
/// form a valid polygon mesh (edge- and vertex-manifold, consistently
/// oriented).
pub fn is_closed_manifold(mesh: &TriMesh) -> Result<(bool, bool)> {
    const W: &str = "is_closed_manifold";
    let f = flatten(mesh, W)?;
    let bits = ffi::closed_manifold_bits(&f.tri).map_err(|e| cxx_err(W, e))?;
    Ok((bits & 1 != 0, bits & 2 != 0))
}

/// `PMP::experimental::remove_self_intersections`; `Err` when CGAL cannot
/// remove them all. Output faces get the input's single label.
pub fn remove_self_intersections(mesh: &TriMesh) -> Result<TriMesh> {
    const W: &str = "remove_self_intersections";
    let f = flatten(mesh, W)?;
    let label = single_label(mesh, W)?;
    let out = ffi::remove_self_intersections(&f.xyz, &f.tri).map_err(|e| cxx_err(W, e))?;
    let mut m = to_trimesh(out);
    m.labels = vec![label; m.triangles.len()];
    Ok(m)
}
