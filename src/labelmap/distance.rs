//! Exact signed distance fields of a label map's structures.
//!
//! **Signed distance** ([`signed_distance`]): for a structure with inside
//! set `S` (voxels carrying its label), `sdf(v) = -d(v, outside)` for `v`
//! in `S` and `sdf(v) = +d(v, S)` otherwise, where `d(v, A)` is the exact
//! Euclidean distance (mm, per-axis spacing) from the centre of `v` to the
//! nearest voxel centre of `A`, over the voxels of the grid only; where the
//! other class does not occur at all (an absent structure, or one filling
//! the grid) the distance is the grid's diagonal length in mm. Negative
//! inside, positive outside, and symmetric: the complement's field is
//! exactly the negation, and the zero level of the trilinearly interpolated
//! field lies halfway between neighbouring inside and outside centres,
//! where the boundary of a voxelised shape is (Maurer's map puts 0 on the
//! inside contour voxels instead, half a voxel inward). Training samples
//! are its main user.
//!
//! **Transform**: Felzenszwalb & Huttenlocher's separable squared-distance
//! transform (lower envelope of parabolas), one pass per axis with that
//! axis's squared spacing as weight, in f64, parallel over lines (rayon).
//! It is exact: the tests compare it bit for bit with brute force. Each
//! structure needs two transforms (to its inside, for outside voxels; to
//! its outside, for inside voxels); the second runs on the structure's
//! bounding box grown by one voxel only.

use rayon::prelude::*;

use super::LabelMap;
use crate::base::anatomy::Structure;

/// Per-line work buffers of the lower-envelope pass.
struct Line {
    f: Vec<f64>,
    out: Vec<f64>,
    /// Envelope: parabola apexes, their `f + w q^2`, and where each starts.
    v: Vec<usize>,
    h: Vec<f64>,
    z: Vec<f64>,
}

impl Line {
    fn new(n: usize) -> Line {
        Line {
            f: vec![0.0; n],
            out: vec![0.0; n],
            v: Vec::with_capacity(n),
            h: Vec::with_capacity(n),
            z: Vec::with_capacity(n),
        }
    }

    /// `out[p] = min_q f[q] + w (p - q)^2` (infinite where every `f` is).
    fn envelope(&mut self, w: f64) {
        let n = self.f.len();
        self.v.clear();
        self.h.clear();
        self.z.clear();
        let two_w = 2.0 * w;
        for q in 0..n {
            let fq = self.f[q];
            if fq == f64::INFINITY {
                continue;
            }
            let hq = fq + w * (q as f64 * q as f64);
            let mut s = f64::NEG_INFINITY;
            while let (Some(&r), Some(&hr), Some(&zr)) =
                (self.v.last(), self.h.last(), self.z.last())
            {
                s = (hq - hr) / (two_w * (q - r) as f64);
                if s > zr {
                    break;
                }
                self.v.pop();
                self.h.pop();
                self.z.pop();
                s = f64::NEG_INFINITY;
            }
            self.v.push(q);
            self.h.push(hq);
            self.z.push(s);
        }
        if self.v.is_empty() {
            self.out.fill(f64::INFINITY);
            return;
        }
        let m = self.v.len();
        let (f, v, z) = (&self.f, &self.v, &self.z);
        let at = |p: usize, r: usize| {
            let d = p as f64 - r as f64;
            f[r] + w * (d * d)
        };
        let mut k = 0;
        for (p, out) in self.out.iter_mut().enumerate() {
            let x = p as f64;
            while k + 1 < m && z[k + 1] < x {
                k += 1;
            }
            let mut best = at(p, v[k]);
            // At a breakpoint (up to rounding) both parabolas are candidates.
            if k + 1 < m && z[k + 1] - x < 1e-6 {
                best = best.min(at(p, v[k + 1]));
            }
            if k > 0 && x - z[k] < 1e-6 {
                best = best.min(at(p, v[k - 1]));
            }
            *out = best;
        }
    }
}

/// First pass along x straight from the sites: `w d^2`, `d` the index
/// distance to the nearest site on the line.
fn x_pass(labels: &[u8], site: impl Fn(u8) -> bool, w: f64, out: &mut [f64]) {
    let n = labels.len();
    let mut last: Option<usize> = None;
    for p in 0..n {
        if site(labels[p]) {
            last = Some(p);
        }
        out[p] = last.map_or(f64::INFINITY, |q| (p - q) as f64);
    }
    let mut next: Option<usize> = None;
    for p in (0..n).rev() {
        if site(labels[p]) {
            next = Some(p);
        }
        if let Some(q) = next {
            let d = (q - p) as f64;
            if d < out[p] {
                out[p] = d;
            }
        }
        let d = out[p];
        out[p] = if d.is_finite() {
            w * (d * d)
        } else {
            f64::INFINITY
        };
    }
}

/// A box of voxels: `lo[a] .. lo[a] + len[a]` along each axis.
#[derive(Clone, Copy, Debug)]
struct Region {
    lo: [usize; 3],
    len: [usize; 3],
}

impl Region {
    fn count(&self) -> usize {
        self.len[0] * self.len[1] * self.len[2]
    }
}

/// Squared distance (mm^2) from every voxel centre of `region` to the
/// nearest site inside `region`, in the region's "j-major" layout
/// `i + nx * (k + nz * j)` (region-relative indices); infinite where there
/// is no site. `sites` (region-relative) bounds where sites can be: lines
/// outside it are known to be infinite after the first passes and skipped.
fn squared_edt(
    labels: &[u8],
    full: [usize; 3],
    region: Region,
    sites: Region,
    spacing: [f64; 3],
    site: impl Fn(u8) -> bool + Sync,
) -> Vec<f64> {
    let [nx, ny, nz] = region.len;
    let n = region.count();
    if n == 0 {
        return Vec::new();
    }
    let w = spacing.map(|h| h * h);
    let in_sites = |a: usize, x: usize| (sites.lo[a]..sites.lo[a] + sites.len[a]).contains(&x);
    // x then y, one z slab per task (the slab stays in cache).
    let mut g = vec![f64::INFINITY; n];
    g.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slab)| {
        if !in_sites(2, k) {
            return;
        }
        for j in (0..ny).filter(|&j| in_sites(1, j)) {
            let row = region.lo[0] + full[0] * ((region.lo[1] + j) + full[1] * (region.lo[2] + k));
            x_pass(
                &labels[row..row + nx],
                &site,
                w[0],
                &mut slab[j * nx..(j + 1) * nx],
            );
        }
        column_pass(slab, nx, ny, w[1]);
    });
    // z, one (x, z) plane per task, written j-major so the planes are disjoint.
    let mut t = vec![0.0f64; n];
    t.par_chunks_mut(nx * nz)
        .enumerate()
        .for_each(|(j, plane)| {
            for k in 0..nz {
                let row = nx * (j + ny * k);
                plane[k * nx..(k + 1) * nx].copy_from_slice(&g[row..row + nx]);
            }
            column_pass(plane, nx, nz, w[2]);
        });
    t
}

/// The lower-envelope pass along the columns of a `nx` x `len` block laid
/// out `i + nx * c`: every column `i` in place, with squared spacing `w`.
fn column_pass(block: &mut [f64], nx: usize, len: usize, w: f64) {
    let mut line = Line::new(len);
    for i in 0..nx {
        for c in 0..len {
            line.f[c] = block[i + nx * c];
        }
        line.envelope(w);
        for c in 0..len {
            block[i + nx * c] = line.out[c];
        }
    }
}

/// Length of the grid's diagonal (mm): the distance used when the other
/// class is absent.
fn grid_diagonal_mm(dims: [usize; 3], spacing: [f64; 3]) -> f64 {
    (0..3)
        .map(|a| (dims[a] as f64 * spacing[a]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Bounding box of the voxels carrying `label`, or `None`.
fn bounding_box(map: &LabelMap, label: u8) -> Option<Region> {
    let [nx, ny, _] = map.dims;
    let slab = nx * ny;
    if slab == 0 {
        return None;
    }
    let boxes: Vec<Option<([usize; 3], [usize; 3])>> = map
        .data
        .par_chunks(slab)
        .enumerate()
        .map(|(k, s)| {
            let mut b: Option<([usize; 3], [usize; 3])> = None;
            for (v, _) in s.iter().enumerate().filter(|(_, &l)| l == label) {
                let p = [v % nx, v / nx, k];
                let (lo, hi) = b.get_or_insert((p, p));
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
            b
        })
        .collect();
    let (lo, hi) = boxes.into_iter().flatten().reduce(|(l1, h1), (l2, h2)| {
        (
            std::array::from_fn(|a| l1[a].min(l2[a])),
            std::array::from_fn(|a| h1[a].max(h2[a])),
        )
    })?;
    Some(Region {
        lo,
        len: std::array::from_fn(|a| hi[a] + 1 - lo[a]),
    })
}

/// Signed distance (mm) of every voxel centre to the boundary of `s`:
/// negative inside, positive outside, `|sdf|` the exact distance to the
/// nearest voxel centre of the other class (see the module docs). Uses the
/// per-axis spacing [`LabelMap::spacing`] (exact for affines with
/// orthogonal columns: scalings and rotations). Parallel over lines.
///
/// Work is confined to the structure's bounding box where it can be: the
/// nearest outside voxel of an inside voxel always has an inside face
/// neighbour (a step from it towards the inside voxel gets closer, so it
/// is not outside), hence lies in the box grown by one voxel.
pub fn signed_distance(map: &LabelMap, s: Structure) -> Vec<f32> {
    let label = s.label();
    let dims = map.dims;
    let spacing = map.spacing();
    let [nx, ny, nz] = dims;
    let n = map.data.len();
    let fallback = grid_diagonal_mm(dims, spacing);
    let Some(bbox) = bounding_box(map, label) else {
        return vec![fallback as f32; n];
    };
    let full = Region {
        lo: [0; 3],
        len: dims,
    };
    // The box grown by one voxel, clipped to the grid.
    let lo: [usize; 3] = std::array::from_fn(|a| bbox.lo[a].saturating_sub(1));
    let grown = Region {
        lo,
        len: std::array::from_fn(|a| (bbox.lo[a] + bbox.len[a] + 1).min(dims[a]) - lo[a]),
    };
    let (d_in, d_out) = rayon::join(
        || squared_edt(&map.data, dims, full, bbox, spacing, |l| l == label),
        || {
            squared_edt(
                &map.data,
                dims,
                grown,
                Region {
                    lo: [0; 3],
                    len: grown.len,
                },
                spacing,
                |l| l != label,
            )
        },
    );
    let [gx, _, gz] = grown.len;
    let mut sdf = vec![0.0f32; n];
    sdf.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..ny {
                for i in 0..nx {
                    let v = i + nx * j;
                    let (sq, sign) = if map.data[v + k * nx * ny] == label {
                        let (r, q, p) = (i - grown.lo[0], j - grown.lo[1], k - grown.lo[2]);
                        (d_out[r + gx * (p + gz * q)], -1.0)
                    } else {
                        (d_in[i + nx * (k + nz * j)], 1.0)
                    };
                    let d = if sq.is_finite() { sq.sqrt() } else { fallback };
                    slab[v] = (sign * d) as f32;
                }
            }
        });
    sdf
}

/// Distance (mm) from every voxel centre to the nearest voxel of `s`, as
/// [`signed_distance`] gives it outside `s` (0 on `s`), but only where it
/// is at most `max_mm`: the transform runs on the structure's bounding box
/// grown by `max_mm` (every site lies in it, so it is exact there), and
/// voxels beyond it are infinite. For a band around a structure at a
/// fraction of a whole-grid transform's cost; infinite everywhere if `s`
/// is absent.
pub fn distance_within(map: &LabelMap, s: Structure, max_mm: f64) -> Vec<f32> {
    distance_to_label(map, s.label(), max_mm)
}

/// [`distance_within`] for any label value, a marker as well as a structure.
pub fn distance_to_label(map: &LabelMap, label: u8, max_mm: f64) -> Vec<f32> {
    let dims = map.dims;
    let spacing = map.spacing();
    let [nx, ny, _] = dims;
    let mut out = vec![f32::INFINITY; map.data.len()];
    let Some(bbox) = bounding_box(map, label) else {
        return out;
    };
    let margin: [usize; 3] = std::array::from_fn(|a| (max_mm / spacing[a]).ceil() as usize + 1);
    let lo: [usize; 3] = std::array::from_fn(|a| bbox.lo[a].saturating_sub(margin[a]));
    let band = Region {
        lo,
        len: std::array::from_fn(|a| (bbox.lo[a] + bbox.len[a] + margin[a]).min(dims[a]) - lo[a]),
    };
    let sites = Region {
        lo: std::array::from_fn(|a| bbox.lo[a] - lo[a]),
        len: bbox.len,
    };
    let sq = squared_edt(&map.data, dims, band, sites, spacing, |l| l == label);
    let [bx, _, bz] = band.len;
    out.par_chunks_mut(nx * ny)
        .enumerate()
        .filter(|(k, _)| (band.lo[2]..band.lo[2] + band.len[2]).contains(k))
        .for_each(|(k, slab)| {
            let p = k - band.lo[2];
            for q in 0..band.len[1] {
                for r in 0..bx {
                    let d = sq[r + bx * (p + bz * q)];
                    if d.is_finite() && d.sqrt() <= max_mm {
                        slab[(band.lo[0] + r) + nx * (band.lo[1] + q)] = d.sqrt() as f32;
                    }
                }
            }
        });
    out
}

/// [`signed_distance`] for all seven structures, in [`Structure::ALL`]
/// order, computed in parallel.
pub fn signed_distances(map: &LabelMap) -> [Vec<f32>; Structure::COUNT] {
    let all: Vec<Vec<f32>> = Structure::ALL
        .par_iter()
        .map(|&s| signed_distance(map, s))
        .collect();
    all.try_into().expect("one field per structure")
}
