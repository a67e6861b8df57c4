//! Label maps: a 3-D grid of internal labels (0 background, 1..=7 in
//! [`crate::base::anatomy::Structure`] order) with the voxel-to-world affine (mm,
//! NIfTI's RAS+ world frame). Data are stored x fastest (NIfTI order):
//! `index = i + nx * (j + ny * k)`.

pub mod blur;
pub mod dataset;
pub mod distance;
pub mod messy;
pub mod nifti;
pub mod resample;
pub mod topology;

use nalgebra::{Matrix4, Vector4};

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};

/// Largest grid (voxels) the tool makes a label map for: 2^30, a 1024^3
/// grid (1 GiB of labels and several times that of working memory), far
/// beyond any cardiac CT. Checked before allocating.
pub const MAX_GRID_VOXELS: usize = 1 << 30;

/// The voxel count of `dims`, or an error that says what asked for the
/// grid, how large it would be, and which option to change.
pub fn check_grid(dims: [usize; 3], what: &str, option: &str) -> Result<usize> {
    let n = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    match n.filter(|&n| n <= MAX_GRID_VOXELS) {
        Some(n) => Ok(n),
        None => Err(Error::Invalid(format!(
            "{what} would be a grid of {dims:?} voxels ({}), more than the {} (2^30) this tool allocates: change {option}",
            n.map_or("more than 2^64".to_string(), |n| format!("{:.1} GiB of labels", n as f64 / (1u64 << 30) as f64)),
            MAX_GRID_VOXELS
        ))),
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct LabelMap {
    pub dims: [usize; 3],
    /// Internal labels, x fastest.
    pub data: Vec<u8>,
    /// Voxel index (i, j, k, 1) -> world (x, y, z, 1) in mm.
    pub affine: Matrix4<f64>,
}

impl LabelMap {
    /// An all-background map.
    pub fn new(dims: [usize; 3], affine: Matrix4<f64>) -> LabelMap {
        LabelMap {
            dims,
            data: vec![0; dims[0] * dims[1] * dims[2]],
            affine,
        }
    }

    /// An axis-aligned isotropic grid: voxel (i,j,k) centre at origin + spacing*(i,j,k).
    pub fn isotropic(dims: [usize; 3], spacing_mm: f64, origin_mm: [f64; 3]) -> LabelMap {
        let mut a = Matrix4::identity();
        for ax in 0..3 {
            a[(ax, ax)] = spacing_mm;
            a[(ax, 3)] = origin_mm[ax];
        }
        LabelMap::new(dims, a)
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> u8 {
        self.data[self.index(i, j, k)]
    }

    /// Voxel size along each index axis (mm): the norms of the affine's columns.
    pub fn spacing(&self) -> [f64; 3] {
        let mut s = [0.0; 3];
        for (ax, v) in s.iter_mut().enumerate() {
            *v = self.affine.fixed_view::<3, 1>(0, ax).norm();
        }
        s
    }

    /// Volume of one voxel (mm^3): |det| of the affine's linear part.
    pub fn voxel_volume(&self) -> f64 {
        self.affine.fixed_view::<3, 3>(0, 0).determinant().abs()
    }

    /// World position (mm) of a voxel centre, at fractional index coordinates.
    pub fn world(&self, ijk: [f64; 3]) -> [f64; 3] {
        let w = self.affine * Vector4::new(ijk[0], ijk[1], ijk[2], 1.0);
        [w[0], w[1], w[2]]
    }

    /// World position (mm) of the centre of voxel `v` (linear index, x
    /// fastest).
    pub fn voxel_world(&self, v: usize) -> [f64; 3] {
        let [nx, ny, _] = self.dims;
        self.world([
            (v % nx) as f64,
            ((v / nx) % ny) as f64,
            (v / (nx * ny)) as f64,
        ])
    }

    /// Voxel count of every label value 0..=7.
    pub fn label_counts(&self) -> [usize; 8] {
        let mut c = [0usize; 8];
        for &l in &self.data {
            c[(l as usize).min(7)] += 1;
        }
        c
    }

    /// Voxel count of one structure.
    pub fn count(&self, s: Structure) -> usize {
        self.label_counts()[s.label() as usize]
    }
}

/// A sub-box of a grid: first index and size per axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crop {
    pub lo: [usize; 3],
    pub dims: [usize; 3],
}

impl Crop {
    /// The box of the voxels whose label passes `keep`, grown by `margin`
    /// voxels per axis and clipped to the grid; `None` when none passes.
    pub fn around(map: &LabelMap, keep: impl Fn(u8) -> bool, margin: [usize; 3]) -> Option<Crop> {
        let [nx, ny, _] = map.dims;
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        for (v, _) in map.data.iter().enumerate().filter(|(_, &l)| keep(l)) {
            let ijk = [v % nx, (v / nx) % ny, v / (nx * ny)];
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a]);
            }
        }
        if lo[0] == usize::MAX {
            return None;
        }
        let mut c = Crop {
            lo: [0; 3],
            dims: [0; 3],
        };
        for a in 0..3 {
            c.lo[a] = lo[a].saturating_sub(margin[a]);
            let end = (hi[a] + margin[a] + 1).min(map.dims[a]);
            c.dims[a] = end - c.lo[a];
        }
        Some(c)
    }

    pub fn voxels(&self) -> usize {
        self.dims.iter().product()
    }

    /// The cropped map: the box's voxels with the crop's own affine, so
    /// every voxel keeps its world position.
    pub fn extract(&self, map: &LabelMap) -> LabelMap {
        let mut out = LabelMap::new(self.dims, self.affine(map));
        let [cx, cy, cz] = self.dims;
        for k in 0..cz {
            for j in 0..cy {
                let src = map.index(self.lo[0], self.lo[1] + j, self.lo[2] + k);
                let dst = out.index(0, j, k);
                out.data[dst..dst + cx].copy_from_slice(&map.data[src..src + cx]);
            }
        }
        out
    }

    /// The crop's own voxel -> world affine.
    pub fn affine(&self, map: &LabelMap) -> Matrix4<f64> {
        let lo = self.lo.map(|x| x as f64);
        let shift = map.world(lo);
        let mut a = map.affine;
        for r in 0..3 {
            a[(r, 3)] = shift[r];
        }
        a
    }
}
