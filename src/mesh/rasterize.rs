//! Closed surfaces back to a label map (image-segmentation pairs of
//! generated anatomies): a voxel carries a structure when its centre lies
//! inside that structure's closed surface.
//!
//! Inside-ness is ray parity along the grid's first index axis: for every
//! row of voxel centres `(j, k)` the crossings of the row's line with the
//! surface are collected (each triangle, mapped to index space by the
//! inverse affine, is tested only against the rows its projection covers),
//! sorted, and the centres with an odd number of crossings before them are
//! inside. Several shells (Myo's outer and inner walls) are handled by the
//! parity itself. The rows are shifted by a tiny irrational offset so that
//! a line through a vertex or along an edge (which would count a crossing
//! twice or not at all) needs a coincidence of measure zero.
//!
//! Where two structures' surfaces overlap (independently meshed neighbours
//! cross each other by a fraction of an edge), the centre goes to the
//! structure that comes first in [`Structure::ALL`] order.

use nalgebra::{Matrix4, Vector4};
use rayon::prelude::*;

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::labelmap::LabelMap;
use crate::mesh::TriMesh;

/// Offsets of the ray rows (index units), irrational so that they avoid
/// vertices and edges of meshes built on any rational grid.
const ROW_SHIFT: [f64; 2] = [
    1.0e-6 * std::f64::consts::SQRT_2,
    1.0e-6 * 1.732_050_807_568_877_2,
];

/// Inside mask (1 inside) of one closed surface on the grid `dims` with
/// voxel -> mm `affine`: see the module docs.
pub fn inside_mask(mesh: &TriMesh, dims: [usize; 3], affine: &Matrix4<f64>) -> Result<Vec<u8>> {
    let inv = affine
        .try_inverse()
        .ok_or_else(|| Error::Invalid("rasterize: the grid's affine is singular".into()))?;
    let idx: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .map(|p| {
            let q = inv * Vector4::new(p[0], p[1], p[2], 1.0);
            [q[0], q[1], q[2]]
        })
        .collect();
    let [nx, ny, nz] = dims;
    // Crossings per row (j, k), bucketed by k so that rows fill in parallel.
    let mut per_slab: Vec<Vec<(usize, f64)>> = vec![Vec::new(); nz];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| idx[i as usize]);
        let lo = |ax: usize| a[ax].min(b[ax]).min(c[ax]);
        let hi = |ax: usize| a[ax].max(b[ax]).max(c[ax]);
        let (j0, j1) = (lo(1).ceil().max(0.0), hi(1).floor().min(ny as f64 - 1.0));
        let (k0, k1) = (lo(2).ceil().max(0.0), hi(2).floor().min(nz as f64 - 1.0));
        if j0 > j1 + 1.0 || k0 > k1 + 1.0 {
            continue;
        }
        // One row beyond each side: the shift can move a row past an integer bound.
        let (j0, j1) = (
            (j0 - 1.0).max(0.0) as usize,
            (j1 + 1.0).min(ny as f64 - 1.0) as usize,
        );
        let (k0, k1) = (
            (k0 - 1.0).max(0.0) as usize,
            (k1 + 1.0).min(nz as f64 - 1.0) as usize,
        );
        for (k, slab) in per_slab.iter_mut().enumerate().take(k1 + 1).skip(k0) {
            for j in j0..=j1 {
                let (y, z) = (j as f64 + ROW_SHIFT[0], k as f64 + ROW_SHIFT[1]);
                if let Some(x) = row_crossing(a, b, c, y, z) {
                    slab.push((j, x));
                }
            }
        }
    }
    let mut mask = vec![0u8; nx * ny * nz];
    mask.par_chunks_mut(nx * ny)
        .zip(per_slab.par_iter_mut())
        .for_each(|(slab, hits)| {
            hits.sort_by(|p, q| p.0.cmp(&q.0).then(p.1.total_cmp(&q.1)));
            for row in hits.chunk_by(|p, q| p.0 == q.0) {
                let j = row[0].0;
                for pair in row.chunks(2) {
                    if pair.len() < 2 {
                        break; // an open surface: the last crossing has no partner
                    }
                    let from = pair[0].1.ceil().max(0.0) as usize;
                    let to = pair[1].1.floor().min(nx as f64 - 1.0);
                    if to < 0.0 {
                        continue;
                    }
                    for i in from..=(to as usize) {
                        slab[i + nx * j] = 1;
                    }
                }
            }
        });
    Ok(mask)
}

/// Where the line `{(x, y, z)}` (x free) crosses triangle `abc`, if its
/// (y, z) lies inside the triangle's projection (barycentric test).
fn row_crossing(a: [f64; 3], b: [f64; 3], c: [f64; 3], y: f64, z: f64) -> Option<f64> {
    let det = (b[1] - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (b[2] - a[2]);
    if det == 0.0 {
        return None; // the triangle contains the ray direction
    }
    let u = ((y - a[1]) * (c[2] - a[2]) - (c[1] - a[1]) * (z - a[2])) / det;
    let v = ((b[1] - a[1]) * (z - a[2]) - (y - a[1]) * (b[2] - a[2])) / det;
    if u < 0.0 || v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some(a[0] + u * (b[0] - a[0]) + v * (c[0] - a[0]))
}

/// A label map on `dims` / `affine` from the closed surfaces of a labelled
/// mesh (one closed surface per face label): see the module docs.
pub fn rasterize(mesh: &TriMesh, dims: [usize; 3], affine: Matrix4<f64>) -> Result<LabelMap> {
    let mut map = LabelMap::new(dims, affine);
    let labels = mesh.label_set();
    let masks: Vec<(u8, Vec<u8>)> = labels
        .par_iter()
        .map(|&l| Ok((l, inside_mask(&mesh.submesh(l), dims, &affine)?)))
        .collect::<Result<_>>()?;
    for s in Structure::ALL {
        if let Some((_, m)) = masks.iter().find(|(l, _)| *l == s.label()) {
            for (v, &inside) in map.data.iter_mut().zip(m) {
                if inside == 1 && *v == 0 {
                    *v = s.label();
                }
            }
        }
    }
    Ok(map)
}

/// An isotropic grid with `spacing_mm` voxels covering the mesh's bounding
/// box plus `margin_mm` on every side: dims and voxel -> mm affine.
pub fn grid_around(
    mesh: &TriMesh,
    spacing_mm: f64,
    margin_mm: f64,
) -> Result<([usize; 3], Matrix4<f64>)> {
    if mesh.vertices.is_empty() {
        return Err(Error::Invalid("rasterize: the mesh has no vertices".into()));
    }
    if !(spacing_mm.is_finite() && spacing_mm > 0.0) {
        return Err(Error::Invalid(format!(
            "rasterize: spacing must be positive (got {spacing_mm})"
        )));
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &mesh.vertices {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let mut affine = Matrix4::identity();
    let mut dims = [0usize; 3];
    for a in 0..3 {
        let start = lo[a] - margin_mm;
        dims[a] = (((hi[a] + margin_mm - start) / spacing_mm).ceil() as usize)
            .saturating_add(1)
            .max(1);
        affine[(a, a)] = spacing_mm;
        affine[(a, 3)] = start;
    }
    crate::labelmap::check_grid(dims, "the rasterised label map", "`raster_spacing_mm`")?;
    Ok((dims, affine))
}
