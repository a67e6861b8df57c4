//! Training samples from label maps: exact signed distance fields, the
//! reference's boundary-weighted point sampling, occupancy targets, and an
//! on-disk cache of the distance fields.
//!
//! # Conventions
//! - **Grid order**: every per-voxel array here uses the label map's layout,
//!   x fastest: `v = i + nx * (j + ny * k)`.
//! - **Coordinates**: points are always `[x, y, z]`, in the same axis order
//!   as voxel indices `(i, j, k)`, world millimetres and the network cube.
//!   (The reference stacks `(z, y, x)`; we do not flip anywhere.) A voxel
//!   index point goes to world mm through the label map's affine, then to
//!   the cube `[-1, 1]^3` through the one [`CubeMapping`].
//! - **Signed distance** ([`signed_distance`](crate::labelmap::distance::signed_distance)): for a structure with inside
//!   set `S` (voxels carrying its label), `sdf(v) = -d(v, outside)` for
//!   `v` in `S` and `sdf(v) = +d(v, S)` otherwise, where `d(v, A)` is the
//!   exact Euclidean distance (mm, per-axis spacing) from the centre of `v`
//!   to the nearest voxel centre of `A`, over the voxels of the grid only.
//!   Negative inside, positive outside (as SimpleITK's
//!   SignedMaurerDistanceMap with insideIsPositive=false), but symmetric:
//!   the complement's field is exactly the negation, `|sdf| >=` the smallest
//!   spacing, and the zero level of the trilinearly interpolated field lies
//!   halfway between neighbouring inside and outside centres, which is
//!   where the boundary of a voxelised shape is. (Maurer puts 0 on the
//!   inside contour voxels instead, half a voxel inward.) Where the other
//!   class does not occur at all (an absent structure, or one filling the
//!   grid) the distance is the grid's diagonal length in mm.
//! - **Inside indicator**: `sdf < 0`, i.e. the voxel carries the label.
//!   Occupancy targets are its trilinear interpolation, so they are soft
//!   (between 0 and 1) within one voxel of a boundary, as in the reference.
//!   Outside the grid the indicator is continued from the border voxels
//!   (clamped, like `grid_sample(padding_mode='border')`).
//! - **Boundary voxels** ("near"): voxels where `|sdf_c|` is at most one
//!   voxel (the largest spacing) for some channel `c`: on both sides of
//!   every boundary, every voxel with a face neighbour of the other class
//!   (on anisotropic grids also the few whose nearest other-class centre is
//!   a diagonal closer than the largest spacing).
//!
//! # Distance transform
//! [`crate::labelmap::distance`] (exact, separable). [`prepare`] takes a few
//! hundred ms for a 128^3 subject on two cores.
//!
//! # Sampling (the reference's `sample_points_from_sdf`, fixed, plus junctions)
//! `n/4` points are **junction** voxels ([`SubjectSamples::junction`]), drawn
//! uniformly with replacement: boundary voxels where two different blood
//! pools both lie within [`JUNCTION_MM`] (valve planes, arterial roots,
//! septal defects). `n/8` points are **separation** voxels
//! ([`SubjectSamples::separation`]): the other boundary voxels where two
//! pools lie within [`SEPARATION_MM`], the near misses where pools must stay
//! apart (the atrial septum, the aortic root beside the RV infundibulum, a
//! pulmonary atresia's gap). The remaining `n - n/4 - n/4 - n/8` points of
//! the first three quarters are boundary voxels
//! drawn with replacement, weighted by the number of channels near a
//! boundary there (they take the junction or separation share too when a
//! map has none); `n/4` points are drawn over
//! the whole grid with probability proportional to
//! `sum_c exp(20 (max|sdf_c| - |sdf_c|) / mean|sdf_c|)` (max and mean over
//! the grid), evaluated in the shifted, overflow-free form described at
//! [`SubjectSamples::far_prob`]. Every point then gets Gaussian jitter of
//! one voxel (sigma = spacing along each axis, i.e. 1 in index units).
//! Differences from the reference, on purpose: the junction and separation
//! shares are ours. The reference draws its boundary points in proportion to surface
//! area, so the places that decide a heart's topology (a 4 mm septal hole,
//! a 3 mm valve-plane gap, the root where an artery meets a ventricle) get
//! well under 1 % of the points, and a CPU-sized training run learns type
//! templates whose connections are blurred averages; the junction quarter
//! gives those places a fixed share of the loss. Junctions alone taught a
//! model connections and not separations (its templates showed an ASD and
//! an overriding aorta in every type, and no pulmonary atresia), hence the
//! separation share. Boundary voxels are those
//! on both sides of the boundary (the reference's `|sdf| < 1e-3` catches
//! only the inside contour of a Maurer map); the whole-grid quarter is
//! drawn with replacement (an O(1) alias table instead of an O(voxels)
//! draw per call; the jitter makes repeated voxels distinct points, and
//! while no single voxel carries a sizeable share of the weight the two
//! differ negligibly); the coordinates are not flipped and go through the
//! one cube mapping rather than `2(i/128 - 0.5)` (whose +-1 is off the
//! `align_corners=True` grid by a voxel).
//!
//! # Cache
//! [`prepare_cached`] keeps the seven fields of a subject in one file under
//! a SHA-256 key of the label-map file and the grid; the sampling tables
//! are rebuilt from them on load (tens of ms).

use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Vector4};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::base::anatomy::{CubeMapping, Structure};
use crate::base::error::{Error, Result};
use crate::base::fsutil::write_atomic;
use crate::labelmap::distance::signed_distances;
use crate::labelmap::LabelMap;

/// Occupancy channels, one per structure in [`Structure::ALL`] order.
pub const CHANNELS: usize = Structure::COUNT;

/// The reference's `factor` in the whole-grid sampling weight.
pub const FAR_FACTOR: f64 = 20.0;

/// A boundary voxel is a junction voxel when at least two different blood
/// pools (every structure but Myo) have `|sdf| <=` this many mm there: two
/// pools in contact or separated by a gap of up to about twice this.
pub const JUNCTION_MM: f32 = 3.0;

/// A boundary voxel that is not a junction voxel is a *separation* voxel
/// when two different blood pools have `|sdf| <=` this many mm there: the
/// near misses, where two pools that must not touch come within a few mm
/// (the atrial septum, the aortic root beside the RV infundibulum, the
/// 4-8 mm gap of a pulmonary atresia). Junction voxels alone teach where
/// pools connect and almost nothing about where they must stay apart.
pub const SEPARATION_MM: f32 = 7.0;

/// Version of the cache file format and of the definition of its content;
/// part of the cache key, so a change invalidates old caches.
pub const CACHE_FORMAT_VERSION: u32 = 1;

const CACHE_MAGIC: &[u8; 8] = b"CHDMSDF\0";
/// Magic, version (u32), channels (u32), dims (3 x u64), affine (16 x f64,
/// column-major); then the payload, then its checksum (u64).
const CACHE_HEADER_LEN: usize = 8 + 4 + 4 + 3 * 8 + 16 * 8;

// ---------------------------------------------------------------------------
// Per-subject sample sets.

/// Everything needed to draw training points for one subject.
#[derive(Clone, Debug)]
pub struct SubjectSamples {
    pub dims: [usize; 3],
    /// Voxel index (i, j, k, 1) -> world (x, y, z, 1) in mm.
    pub affine: Matrix4<f64>,
    /// Seven signed distance channels (mm), [`Structure::ALL`] order, grid layout.
    pub sdf: Vec<Vec<f32>>,
    /// Bit `c` set where channel `c` is inside (`sdf[c] < 0`).
    pub inside: Vec<u8>,
    /// Boundary voxels (indices), ascending.
    pub near: Vec<u32>,
    /// Number of channels near a boundary at each `near` voxel (1..=7).
    pub near_weight: Vec<f32>,
    /// Junction voxels (indices), ascending: the `near` voxels where at
    /// least two blood pools have `|sdf| <=` [`JUNCTION_MM`].
    pub junction: Vec<u32>,
    /// Separation voxels (indices), ascending: the other `near` voxels
    /// where at least two blood pools have `|sdf| <=` [`SEPARATION_MM`].
    pub separation: Vec<u32>,
    /// Alias table (Vose) over all voxels for the whole-grid quarter: draw a
    /// voxel `i` uniformly, keep it with probability `far_prob[i]`, else
    /// take `far_alias[i]`. The distribution is proportional to
    /// `sum_c exp(20 (max_c - |sdf_c|) / mean_c)`, computed as
    /// `sum_c exp(20 (max_c / mean_c - M) - 20 |sdf_c| / mean_c)` with
    /// `M = max_c max_c / mean_c`: the same distribution up to a constant,
    /// with every exponent <= 0 (no overflow), and the largest term of the
    /// voxel nearest a boundary >= e^-20 (no total underflow).
    pub far_prob: Vec<f32>,
    pub far_alias: Vec<u32>,
    /// Inclusive running sum of `near_weight` (exact integers).
    near_cum: Vec<u64>,
}

/// Builds the sample set of a label map (all seven distance fields plus the
/// sampling tables).
///
/// # Panics
/// If the grid has more than `u32::MAX` voxels.
pub fn prepare(map: &LabelMap) -> SubjectSamples {
    let sdf = signed_distances(map).into_iter().collect();
    SubjectSamples::from_sdf(map.dims, map.affine, sdf)
}

/// Vose's alias method; `w` non-negative with positive `total`.
fn alias_table(w: &[f64], total: f64) -> (Vec<f32>, Vec<u32>) {
    let n = w.len();
    let scale = n as f64 / total;
    let mut prob: Vec<f64> = w.iter().map(|&x| x * scale).collect();
    let mut alias: Vec<u32> = (0..n as u32).collect();
    let mut small: Vec<u32> = Vec::new();
    let mut large: Vec<u32> = Vec::new();
    for (i, &p) in prob.iter().enumerate() {
        if p < 1.0 {
            small.push(i as u32);
        } else {
            large.push(i as u32);
        }
    }
    while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
        small.pop();
        alias[s as usize] = l;
        let rest = (prob[l as usize] + prob[s as usize]) - 1.0;
        prob[l as usize] = rest;
        if rest < 1.0 {
            large.pop();
            small.push(l);
        }
    }
    // What is left is 1 up to rounding.
    for i in small.into_iter().chain(large) {
        prob[i as usize] = 1.0;
        alias[i as usize] = i;
    }
    (prob.into_iter().map(|p| p as f32).collect(), alias)
}

impl SubjectSamples {
    /// The sample set from already computed distance channels (seven, each
    /// `dims` long, grid layout, the sign convention of
    /// [`signed_distance`](crate::labelmap::distance::signed_distance)).
    ///
    /// # Panics
    /// If the channel count or lengths do not match `dims`, or the grid has
    /// more than `u32::MAX` voxels.
    pub fn from_sdf(dims: [usize; 3], affine: Matrix4<f64>, sdf: Vec<Vec<f32>>) -> SubjectSamples {
        let n = dims[0] * dims[1] * dims[2];
        assert_eq!(sdf.len(), CHANNELS, "expected {CHANNELS} distance channels");
        assert!(
            sdf.iter().all(|c| c.len() == n),
            "distance channels must have {n} voxels"
        );
        assert!(
            n <= u32::MAX as usize,
            "grid of {n} voxels is too large (at most 2^32 - 1)"
        );
        let spacing: [f64; 3] = std::array::from_fn(|a| affine.fixed_view::<3, 1>(0, a).norm());
        let h_max = spacing.iter().copied().fold(0.0, f64::max);
        let near_limit = (h_max * (1.0 + 1e-6)) as f32;
        // One pass per z slab (deterministic order whatever the schedule).
        let slab = (dims[0] * dims[1]).max(1);
        let mut inside = vec![0u8; n];
        let parts: Vec<SlabScan> = inside
            .par_chunks_mut(slab)
            .enumerate()
            .map(|(k, bits)| SlabScan::of(&sdf, k * slab, bits, near_limit))
            .collect();
        let tables = BoundaryTables::merge(&parts);
        drop(parts);
        let (far_prob, far_alias) = far_table(&sdf, n, slab, &tables);
        SubjectSamples {
            dims,
            affine,
            sdf,
            inside,
            near: tables.near,
            near_weight: tables.near_weight,
            junction: tables.junction,
            separation: tables.separation,
            far_prob,
            far_alias,
            near_cum: tables.near_cum,
        }
    }

    /// Frees the seven distance channels, keeping what sampling and targets
    /// use (inside bits and tables): 28 bytes less per voxel, 56 MB for a
    /// 128^3 subject, when a whole cohort stays in memory for training.
    pub fn drop_distance_fields(&mut self) {
        self.sdf = Vec::new();
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.inside.len()
    }

    pub fn is_empty(&self) -> bool {
        self.inside.is_empty()
    }

    /// Voxel index triple of a linear index.
    fn ijk(&self, v: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [v % nx, (v / nx) % ny, v / (nx * ny)]
    }

    /// Trilinear interpolation of the inside indicators at fractional voxel
    /// index `p`, each coordinate clamped to the grid (border padding).
    fn occupancy_at_index(&self, p: [f64; 3]) -> [f32; CHANNELS] {
        let [nx, ny, _] = self.dims;
        let mut base = [0usize; 3];
        let mut step = [0usize; 3];
        let mut t = [0.0f64; 3];
        for a in 0..3 {
            let n = self.dims[a];
            let x = if p[a].is_nan() {
                0.0
            } else {
                p[a].clamp(0.0, (n - 1) as f64)
            };
            if n == 1 {
                continue;
            }
            let i0 = (x.floor() as usize).min(n - 2);
            base[a] = i0;
            step[a] = 1;
            t[a] = x - i0 as f64;
        }
        let mut acc = [0.0f64; CHANNELS];
        for corner in 0..8 {
            let mut wgt = 1.0;
            let mut idx = [0usize; 3];
            for a in 0..3 {
                let hi = (corner >> a) & 1 == 1;
                idx[a] = base[a] + if hi { step[a] } else { 0 };
                wgt *= if hi { t[a] } else { 1.0 - t[a] };
            }
            if wgt == 0.0 {
                continue;
            }
            let bits = self.inside[idx[0] + nx * (idx[1] + ny * idx[2])];
            for (c, a) in acc.iter_mut().enumerate() {
                if (bits >> c) & 1 == 1 {
                    *a += wgt;
                }
            }
        }
        acc.map(|x| x.clamp(0.0, 1.0) as f32)
    }
}

/// What one z slab of a subject contributes to its sampling tables (and,
/// written into `bits`, the slab's inside bits).
struct SlabScan {
    near: Vec<(u32, f32)>,
    junction: Vec<u32>,
    separation: Vec<u32>,
    sum: [f64; CHANNELS],
    max: [f32; CHANNELS],
}

impl SlabScan {
    /// Scans voxels `first..first + bits.len()`: inside bits, boundary
    /// voxels and their weights, junction and separation voxels, and per
    /// channel the sum and max of |sdf|.
    fn of(sdf: &[Vec<f32>], first: usize, bits: &mut [u8], near_limit: f32) -> SlabScan {
        let pools: Vec<usize> = Structure::ALL
            .iter()
            .filter(|s| s.is_blood_pool())
            .map(|s| s.index())
            .collect();
        let mut part = SlabScan {
            near: Vec::new(),
            junction: Vec::new(),
            separation: Vec::new(),
            sum: [0.0; CHANNELS],
            max: [0.0; CHANNELS],
        };
        for (o, b) in bits.iter_mut().enumerate() {
            let v = first + o;
            let mut count = 0u8;
            for (c, channel) in sdf.iter().enumerate() {
                let x = channel[v];
                let d = x.abs();
                *b |= u8::from(x < 0.0) << c;
                count += u8::from(d <= near_limit);
                part.sum[c] += d as f64;
                part.max[c] = part.max[c].max(d);
            }
            if count > 0 {
                part.near.push((v as u32, count as f32));
                let within = |mm: f32| pools.iter().filter(|&&c| sdf[c][v].abs() <= mm).count();
                if within(JUNCTION_MM) >= 2 {
                    part.junction.push(v as u32);
                } else if within(SEPARATION_MM) >= 2 {
                    part.separation.push(v as u32);
                }
            }
        }
        part
    }
}

/// The boundary tables of a subject and the per-channel |sdf| sums and
/// maxima, joined from its slabs in order.
struct BoundaryTables {
    near: Vec<u32>,
    near_weight: Vec<f32>,
    near_cum: Vec<u64>,
    junction: Vec<u32>,
    separation: Vec<u32>,
    sum: [f64; CHANNELS],
    max: [f64; CHANNELS],
}

impl BoundaryTables {
    fn merge(parts: &[SlabScan]) -> BoundaryTables {
        let mut t = BoundaryTables {
            near: Vec::new(),
            near_weight: Vec::new(),
            near_cum: Vec::new(),
            junction: Vec::new(),
            separation: Vec::new(),
            sum: [0.0; CHANNELS],
            max: [0.0; CHANNELS],
        };
        let mut acc = 0u64;
        for p in parts {
            t.junction.extend_from_slice(&p.junction);
            t.separation.extend_from_slice(&p.separation);
            for &(v, w) in &p.near {
                t.near.push(v);
                t.near_weight.push(w);
                acc += w as u64;
                t.near_cum.push(acc);
            }
            for c in 0..CHANNELS {
                t.sum[c] += p.sum[c];
                t.max[c] = t.max[c].max(p.max[c] as f64);
            }
        }
        t
    }
}

/// The whole-grid quarter's alias table (see [`SubjectSamples::far_prob`]).
fn far_table(sdf: &[Vec<f32>], n: usize, slab: usize, t: &BoundaryTables) -> (Vec<f32>, Vec<u32>) {
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    // |sdf| >= the smallest spacing > 0; the guard is for degenerate affines.
    let mean = t.sum.map(|m| (m / n as f64).max(f64::MIN_POSITIVE));
    let ratio: [f64; CHANNELS] = std::array::from_fn(|c| t.max[c] / mean[c]);
    let top = ratio.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let offset: [f64; CHANNELS] = std::array::from_fn(|c| FAR_FACTOR * (ratio[c] - top));
    let gain: [f64; CHANNELS] = std::array::from_fn(|c| FAR_FACTOR / mean[c]);
    let mut w = vec![0.0f64; n];
    let totals: Vec<f64> = w
        .par_chunks_mut(slab)
        .enumerate()
        .map(|(k, out)| {
            let mut total = 0.0;
            for (o, x) in out.iter_mut().enumerate() {
                let v = k * slab + o;
                let mut sum = 0.0;
                for c in 0..CHANNELS {
                    let e = offset[c] - gain[c] * sdf[c][v].abs() as f64;
                    // Terms below e^-80 weigh < 1e-34 against a total
                    // >= e^-20: below the table's f32 resolution, as is
                    // the error of the f32 exponential.
                    if e > -80.0 {
                        sum += (e as f32).exp() as f64;
                    }
                }
                *x = sum;
                total += sum;
            }
            total
        })
        .collect();
    alias_table(&w, totals.iter().sum())
}

/// Draws `n` training points (see the module docs): `n/4` around junction
/// voxels, `n/8` around separation voxels, the rest of the first
/// three quarters around boundary voxels (a missing junction or separation
/// set gives its share to them), `n/4` over the whole grid (all `n` there
/// when the map has no boundary), each jittered by N(0, 1 voxel) per axis.
/// Returns the points in cube coordinates `[x, y, z]` (through `mapping`)
/// and their seven occupancy targets in [0, 1]. Deterministic given the
/// rng state; empty for an empty grid.
pub fn sample_points(
    s: &SubjectSamples,
    mapping: &CubeMapping,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<[f32; 3]>, Vec<[f32; CHANNELS]>) {
    sample_points_mixed(s, mapping, n, 0, rng)
}

/// [`sample_points`] with `n_uniform` of the whole-grid quarter drawn
/// uniformly over the grid's voxels instead (at most `n/4`; 0 is exactly
/// [`sample_points`], the same draws). The whole-grid weight
/// `exp(20 (max|sdf| - |sdf|) / mean|sdf|)` all but never reaches voxels
/// far from every surface, so a model trained on it alone is free to put
/// detached islands there (measured on the default model: LV voxels 35 mm
/// from any LV); a uniform share is what teaches it that far is empty.
pub fn sample_points_mixed(
    s: &SubjectSamples,
    mapping: &CubeMapping,
    n: usize,
    n_uniform: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<[f32; 3]>, Vec<[f32; CHANNELS]>) {
    if s.is_empty() || n == 0 {
        return (Vec::new(), Vec::new());
    }
    let total_near = s.near_cum.last().copied().unwrap_or(0);
    let share = |set: &[u32], n_set: usize| {
        if set.is_empty() || total_near == 0 {
            0
        } else {
            n_set
        }
    };
    let n_junction = share(&s.junction, n / 4);
    let n_separation = share(&s.separation, n / 8);
    let n_near = if total_near == 0 {
        0
    } else {
        n - n / 4 - n_junction - n_separation
    };
    let mut voxels = Vec::with_capacity(n);
    for _ in 0..n_junction {
        voxels.push(s.junction[rng.gen_range(0..s.junction.len())] as usize);
    }
    for _ in 0..n_separation {
        voxels.push(s.separation[rng.gen_range(0..s.separation.len())] as usize);
    }
    for _ in 0..n_near {
        let u = rng.gen_range(0..total_near);
        voxels.push(s.near[s.near_cum.partition_point(|&c| c <= u)] as usize);
    }
    let len = s.len();
    let n_uniform = n_uniform.min(n - voxels.len());
    for _ in voxels.len()..n - n_uniform {
        let i = rng.gen_range(0..len);
        let u: f32 = rng.gen();
        voxels.push(if u < s.far_prob[i] {
            i
        } else {
            s.far_alias[i] as usize
        });
    }
    for _ in 0..n_uniform {
        voxels.push(rng.gen_range(0..len));
    }
    let mut points = Vec::with_capacity(n);
    let mut targets = Vec::with_capacity(n);
    for v in voxels {
        let ijk = s.ijk(v);
        let mut p = [0.0f64; 3];
        for a in 0..3 {
            let jitter: f64 = rng.sample(StandardNormal);
            p[a] = ijk[a] as f64 + jitter;
        }
        let w = s.affine * Vector4::new(p[0], p[1], p[2], 1.0);
        let cube = mapping.to_cube([w[0], w[1], w[2]]);
        points.push(cube.map(|x| x as f32));
        targets.push(s.occupancy_at_index(p));
    }
    (points, targets)
}

/// Occupancy targets (trilinear inside indicators, border-clamped) at
/// arbitrary world points (mm, `[x, y, z]`), for evaluation.
pub fn occupancy_targets_at(
    s: &SubjectSamples,
    points_mm: &[[f64; 3]],
) -> Result<Vec<[f32; CHANNELS]>> {
    if s.is_empty() {
        return Err(Error::Invalid(
            "cannot evaluate occupancy on an empty grid".into(),
        ));
    }
    let inv = s.affine.try_inverse().ok_or_else(|| {
        Error::Invalid("the label map's affine is singular; cannot locate points".into())
    })?;
    Ok(points_mm
        .par_iter()
        .map(|q| {
            let p = inv * Vector4::new(q[0], q[1], q[2], 1.0);
            s.occupancy_at_index([p[0], p[1], p[2]])
        })
        .collect())
}

// ---------------------------------------------------------------------------
// Cache.

/// Cheap 64-bit checksum of the payload (detects bit rot, not an attacker).
fn checksum(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let x = u64::from_le_bytes(c.try_into().expect("8 bytes"));
        h = (h ^ x).wrapping_mul(0x0000_0100_0000_01b3).rotate_left(29);
    }
    for &b in chunks.remainder() {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^ bytes.len() as u64
}

fn encode_cache(map: &LabelMap, sdf: &[Vec<f32>]) -> Vec<u8> {
    let n: usize = sdf.iter().map(Vec::len).sum();
    let mut out = Vec::with_capacity(CACHE_HEADER_LEN + 4 * n + 8);
    out.extend_from_slice(CACHE_MAGIC);
    out.extend_from_slice(&CACHE_FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(sdf.len() as u32).to_le_bytes());
    for d in map.dims {
        out.extend_from_slice(&(d as u64).to_le_bytes());
    }
    for x in map.affine.iter() {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for channel in sdf {
        for x in channel {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    let sum = checksum(&out[CACHE_HEADER_LEN..]);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// The cached channels if the file is complete, intact and agrees with
/// `map` (dimensions, affine, and the sign of every value with the labels).
fn decode_cache(bytes: &[u8], map: &LabelMap) -> Option<Vec<Vec<f32>>> {
    let n = map.data.len();
    if bytes.len() != CACHE_HEADER_LEN + CHANNELS * n * 4 + 8 || &bytes[..8] != CACHE_MAGIC {
        return None;
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
    if u32_at(8) != CACHE_FORMAT_VERSION || u32_at(12) as usize != CHANNELS {
        return None;
    }
    if (0..3).any(|a| u64_at(16 + 8 * a) != map.dims[a] as u64) {
        return None;
    }
    if map
        .affine
        .iter()
        .enumerate()
        .any(|(e, x)| u64_at(40 + 8 * e) != x.to_bits())
    {
        return None;
    }
    let payload = &bytes[CACHE_HEADER_LEN..bytes.len() - 8];
    if checksum(payload) != u64_at(bytes.len() - 8) {
        return None;
    }
    if n == 0 {
        return Some(vec![Vec::new(); CHANNELS]);
    }
    let sdf: Vec<Vec<f32>> = payload
        .par_chunks_exact(4 * n)
        .map(|c| {
            c.chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                .collect()
        })
        .collect();
    let consistent = (0..CHANNELS).into_par_iter().all(|c| {
        let label = c as u8 + 1;
        sdf[c]
            .iter()
            .zip(&map.data)
            .all(|(&x, &l)| x.is_finite() && x != 0.0 && ((x < 0.0) == (l == label)))
    });
    consistent.then_some(sdf)
}

/// `<hex sha256>.sdf` of the format version, the label-map file's bytes and
/// the grid the map was given on (dims, affine, labels): the same file read
/// with another label convention or resampled onto another grid is another
/// entry, not a stale one.
fn cache_name(file_bytes: &[u8], map: &LabelMap) -> String {
    let mut h = Sha256::new();
    h.update(b"chdmesh sdf cache\0");
    h.update(CACHE_FORMAT_VERSION.to_le_bytes());
    h.update((file_bytes.len() as u64).to_le_bytes());
    h.update(file_bytes);
    for d in map.dims {
        h.update((d as u64).to_le_bytes());
    }
    for x in map.affine.iter() {
        h.update(x.to_le_bytes());
    }
    h.update(&map.data);
    let digest = h.finalize();
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    format!("{hex}.sdf")
}

/// [`prepare`] with the distance fields cached in `cache_dir` (created if
/// needed). The key is the SHA-256 of [`CACHE_FORMAT_VERSION`], the bytes of
/// the label-map file `map_path` and the grid of `map` (normally the map
/// read from that file; a map derived from it, e.g. resampled, gets its own
/// entry). The file `<key>.sdf` holds a header (magic, version, channel
/// count, dims, affine), the seven channels as f32 little-endian in grid
/// layout, and a checksum; it is written atomically
/// ([`crate::base::fsutil::write_atomic`]). A cache file that is truncated,
/// corrupt, of another version or inconsistent with `map` is never
/// trusted: it is rebuilt and replaced.
pub fn prepare_cached(map_path: &Path, map: &LabelMap, cache_dir: &Path) -> Result<SubjectSamples> {
    let path = cache_path(map_path, map, cache_dir)?;
    if let Ok(bytes) = fs::read(&path) {
        if let Some(sdf) = decode_cache(&bytes, map) {
            return Ok(SubjectSamples::from_sdf(map.dims, map.affine, sdf));
        }
    }
    let samples = prepare(map);
    fs::create_dir_all(cache_dir).map_err(|e| Error::io(cache_dir, e))?;
    write_atomic(&path, &encode_cache(map, &samples.sdf))?;
    Ok(samples)
}

/// Path of the cache file [`prepare_cached`] uses for `map` read from `map_path`.
pub fn cache_path(map_path: &Path, map: &LabelMap, cache_dir: &Path) -> Result<PathBuf> {
    let file_bytes = fs::read(map_path).map_err(|e| Error::io(map_path, e))?;
    Ok(cache_dir.join(cache_name(&file_bytes, map)))
}
