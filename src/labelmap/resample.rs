//! Nearest-neighbour resampling of label maps onto new grids.
//!
//! Labels are categorical, so only nearest-neighbour sampling is meaningful:
//! interpolating between label 3 and label 5 would invent label 4. Every
//! output voxel centre is mapped through the inverse input affine and
//! rounded to the nearest input voxel; outside the input it is background.
//! Because the mapping goes through world coordinates, any input orientation
//! (rotated, flipped, permuted axes) is handled alike.
//!
//! Relabelling (e.g. MMWHS -> ImageCHD) is not done here: read the file with
//! one [`crate::base::anatomy::LabelConvention`] and write it with another
//! (`nifti::read_label_map` / `nifti::write_label_map`); maps in memory always
//! hold internal labels.

use nalgebra::{Matrix4, Vector4};
use rayon::prelude::*;

use super::LabelMap;

/// Resamples `map` onto an axis-aligned grid (identity direction, RAS+ as
/// the world frame) of isotropic `spacing_mm`, covering the world bounding
/// box of the input voxel centres; the grid is centred on that box.
///
/// # Panics
/// If `spacing_mm` is not positive and finite, or the map's affine is not
/// invertible (maps read from files always have an invertible affine).
pub fn resample_isotropic(map: &LabelMap, spacing_mm: f64) -> LabelMap {
    assert!(
        spacing_mm.is_finite() && spacing_mm > 0.0,
        "resampling spacing must be positive, got {spacing_mm}"
    );
    let (dims, origin) = isotropic_grid(map, spacing_mm);
    let grid = LabelMap::isotropic(dims, spacing_mm, origin);
    resample_to_grid(map, dims, grid.affine)
}

/// The grid [`resample_isotropic`] makes: its dimensions (saturating, so
/// they can be checked with [`super::check_grid`] before anything is
/// allocated) and its origin.
pub fn isotropic_grid(map: &LabelMap, spacing_mm: f64) -> ([usize; 3], [f64; 3]) {
    let (lo, hi) = world_bounds(map);
    let mut dims = [1usize; 3];
    let mut origin = [0.0; 3];
    for ax in 0..3 {
        let extent = hi[ax] - lo[ax];
        // Enough voxels that the grid reaches both ends (tolerating rounding).
        let n = ((extent / spacing_mm) - 1e-9).ceil().max(0.0) as usize;
        dims[ax] = n.saturating_add(1);
        let covered = (dims[ax] - 1) as f64 * spacing_mm;
        origin[ax] = lo[ax] - (covered - extent) / 2.0;
    }
    (dims, origin)
}

/// Nearest-neighbour resampling of `map` onto the grid `dims` with
/// voxel-to-world `affine` (mm); output voxels outside the input are 0.
/// Runs in parallel over output z slices.
///
/// # Panics
/// If the map's affine is not invertible.
pub fn resample_to_grid(map: &LabelMap, dims: [usize; 3], affine: Matrix4<f64>) -> LabelMap {
    let inverse = map
        .affine
        .try_inverse()
        .expect("label map affine must be invertible to resample");
    // Output index -> input (fractional) index, in one matrix.
    let m = inverse * affine;
    let mut out = LabelMap::new(dims, affine);
    let [nx, ny, _] = dims;
    if out.data.is_empty() {
        return out;
    }
    out.data
        .par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slice)| {
            for j in 0..ny {
                let row_start = m * Vector4::new(0.0, j as f64, k as f64, 1.0);
                let step = m.column(0);
                for (i, o) in slice[j * nx..(j + 1) * nx].iter_mut().enumerate() {
                    let p = [0, 1, 2].map(|a| row_start[a] + i as f64 * step[a]);
                    *o = sample(map, p);
                }
            }
        });
    out
}

/// The label of the input voxel nearest to fractional index `p`, or 0 outside.
#[inline]
fn sample(map: &LabelMap, p: [f64; 3]) -> u8 {
    let mut idx = [0usize; 3];
    for a in 0..3 {
        // Round half up, the same on both sides of zero.
        let r = (p[a] + 0.5).floor();
        if !(r >= 0.0 && r < map.dims[a] as f64) {
            return 0;
        }
        idx[a] = r as usize;
    }
    map.get(idx[0], idx[1], idx[2])
}

/// World bounding box (mm) of the input voxel centres: the extremes of the
/// eight corner voxels, since the affine is linear.
fn world_bounds(map: &LabelMap) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let last = map.dims.map(|d| d.saturating_sub(1) as f64);
    for corner in 0..8 {
        let ijk = [0, 1, 2].map(|a| if corner & (1 << a) != 0 { last[a] } else { 0.0 });
        let w = map.world(ijk);
        for a in 0..3 {
            lo[a] = lo[a].min(w[a]);
            hi[a] = hi[a].max(w[a]);
        }
    }
    (lo, hi)
}
