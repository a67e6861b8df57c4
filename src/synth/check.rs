//! Checks of a synthetic image against its label map, the figures the
//! image-segmentation pairs are judged by: each structure's intensity over
//! its interior, and how well a plain threshold recovers the blood pool.

use serde::Serialize;

use super::tissue::Tissue;
use super::{Appearance, SynthImage};
use crate::base::anatomy::Structure;
use crate::labelmap::LabelMap;

/// Voxels of a structure at least this many voxels (Chebyshev) from any
/// other label: partial volume from the PSF does not reach them.
pub const INTERIOR_RADIUS: usize = 2;
/// Anything brighter is bone: contrast-enhanced blood never gets there.
pub const BONE_HU: f64 = 700.0;

/// Mean and standard deviation of one structure's interior voxels.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct InteriorStats {
    pub structure: &'static str,
    pub voxels: usize,
    pub mean: f64,
    pub sd: f64,
}

/// Whether every voxel within `r` (each axis) of `v` has label `l`.
fn is_interior(map: &LabelMap, v: usize, l: u8, r: usize) -> bool {
    let [nx, ny, nz] = map.dims;
    let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
    if i < r || j < r || k < r || i + r >= nx || j + r >= ny || k + r >= nz {
        return false;
    }
    (k - r..=k + r)
        .all(|kk| (j - r..=j + r).all(|jj| (i - r..=i + r).all(|ii| map.get(ii, jj, kk) == l)))
}

/// [`InteriorStats`] of every structure present.
pub fn interior_stats(map: &LabelMap, image: &SynthImage) -> Vec<InteriorStats> {
    Structure::ALL
        .iter()
        .filter_map(|&s| {
            let l = s.label();
            let values: Vec<f64> = (0..map.data.len())
                .filter(|&v| map.data[v] == l && is_interior(map, v, l, INTERIOR_RADIUS))
                .map(|v| image.data[v] as f64)
                .collect();
            let n = values.len();
            (n > 1).then(|| {
                let mean = values.iter().sum::<f64>() / n as f64;
                let var = values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
                InteriorStats {
                    structure: s.name(),
                    voxels: n,
                    mean,
                    sd: var.sqrt(),
                }
            })
        })
        .collect()
}

/// The threshold at half the blood-pool contrast: halfway between the
/// myocardium's drawn mean and the dimmest blood pool's.
pub fn half_contrast_threshold(a: &Appearance) -> f64 {
    let myo = a.mean_of(Tissue::Heart(Structure::Myo));
    let blood = Structure::ALL
        .iter()
        .filter(|s| s.is_blood_pool())
        .map(|&s| a.mean_of(Tissue::Heart(s)))
        .fold(f64::INFINITY, f64::min);
    myo + 0.5 * (blood - myo)
}

/// Dice of the blood pool recovered by thresholding against the map's
/// blood pools (all together): voxels above [`half_contrast_threshold`],
/// in 6-connected components that hold no bone (a voxel above
/// [`BONE_HU`]) and at least 1 % of the largest such component.
pub fn threshold_blood_pool_dice(map: &LabelMap, image: &SynthImage) -> f64 {
    let t = half_contrast_threshold(&image.appearance);
    // The mask as a one-label map, so the topology checker's components apply.
    let mut mask = LabelMap::new(map.dims, map.affine);
    for (m, &v) in mask.data.iter_mut().zip(&image.data) {
        *m = u8::from(v as f64 > t);
    }
    let comp = crate::diagnose::components(&mask);
    let n = comp.info.len();
    let mut bony = vec![false; n + 1];
    for (v, &c) in comp.ids.iter().enumerate() {
        if c != 0 && image.data[v] as f64 > BONE_HU {
            bony[c as usize] = true;
        }
    }
    let size = |c: usize| comp.info[c - 1].1;
    let largest = (1..=n).filter(|&c| !bony[c]).map(size).max().unwrap_or(0);
    let keep: Vec<bool> = (0..=n)
        .map(|c| c > 0 && !bony[c] && size(c) * 100 >= largest)
        .collect();
    let pool = |l: u8| Structure::from_label(l).is_some_and(Structure::is_blood_pool);
    let (mut both, mut found, mut truth) = (0usize, 0usize, 0usize);
    for (v, &c) in comp.ids.iter().enumerate() {
        let f = keep[c as usize];
        let g = pool(map.data[v]);
        both += usize::from(f && g);
        found += usize::from(f);
        truth += usize::from(g);
    }
    2.0 * both as f64 / (found + truth).max(1) as f64
}
