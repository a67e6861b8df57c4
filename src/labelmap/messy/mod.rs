//! Realistic segmentation defects for testing the mesher on "messy" maps.
//!
//! Real CT segmentations (network output or hand-edited) are never clean:
//! their boundaries are noisy, nearby structures are joined by thin
//! spurious bridges, small pieces hang on a structure only through a voxel
//! edge or corner, stray blobs of a label float far from the structure, and
//! the scan's field of view cuts through the great vessels. Each function
//! here takes a clean map and returns a new map with one kind of defect,
//! drawn deterministically from the caller's stream. None of them erases a
//! structure that is present (a crop that would is never chosen) or writes
//! a label outside 0..=7.

use rand::seq::index::sample;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::LabelMap;

mod septum;
mod sheets;
pub use septum::{cut_septal_opening, unlabel_septum};
pub use sheets::add_contact_sheets;

/// Largest internal label (PA).
const MAX_LABEL: u8 = 7;
/// Ao and PA labels.
const AO: u8 = 6;
const PA: u8 = 7;
/// Longest background gap a bridge spans (voxels along a face-connected path).
const MAX_GAP: usize = 4;
/// An island keeps every voxel farther than this from its own structure (voxels).
const ISLAND_CLEARANCE: isize = 3;

const FACES: [[isize; 3]; 6] = [
    [-1, 0, 0],
    [1, 0, 0],
    [0, -1, 0],
    [0, 1, 0],
    [0, 0, -1],
    [0, 0, 1],
];

/// One kind of defect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Defect {
    /// Noisy boundaries: voxels on an interface take the neighbour's label.
    BoundaryFlips,
    /// Thin spurious bridges joining two nearby structures.
    Bridges,
    /// Small pieces attached to a structure only through voxel edges or corners.
    EdgeFragments,
    /// Stray blobs of a label far from its structure.
    Islands,
    /// A field of view that cuts through the Ao or the PA.
    VesselCrop,
}

impl Defect {
    /// Every defect, in declaration order.
    pub const ALL: [Defect; 5] = [
        Defect::BoundaryFlips,
        Defect::Bridges,
        Defect::EdgeFragments,
        Defect::Islands,
        Defect::VesselCrop,
    ];

    /// A short snake_case name (file names, test output).
    pub fn name(self) -> &'static str {
        match self {
            Defect::BoundaryFlips => "boundary_flips",
            Defect::Bridges => "bridges",
            Defect::EdgeFragments => "edge_fragments",
            Defect::Islands => "islands",
            Defect::VesselCrop => "vessel_crop",
        }
    }
}

/// Index arithmetic on a map's grid (x fastest).
#[derive(Clone, Copy)]
struct Grid {
    n: [usize; 3],
}

impl Grid {
    fn of(map: &LabelMap) -> Grid {
        Grid { n: map.dims }
    }

    #[inline]
    fn coords(self, v: usize) -> [usize; 3] {
        let r = v / self.n[0];
        [v % self.n[0], r % self.n[1], r / self.n[1]]
    }

    #[inline]
    fn index(self, c: [usize; 3]) -> usize {
        c[0] + self.n[0] * (c[1] + self.n[1] * c[2])
    }

    /// `c + d`, if inside the grid.
    #[inline]
    fn step(self, c: [usize; 3], d: [isize; 3]) -> Option<[usize; 3]> {
        let mut r = [0; 3];
        for a in 0..3 {
            r[a] = c[a].checked_add_signed(d[a]).filter(|&x| x < self.n[a])?;
        }
        Some(r)
    }

    #[inline]
    fn neighbour(self, v: usize, d: [isize; 3]) -> Option<usize> {
        self.step(self.coords(v), d).map(|c| self.index(c))
    }

    /// The in-grid 6-neighbours (face neighbours) of voxel `v`.
    #[inline]
    fn faces(self, v: usize) -> impl Iterator<Item = usize> {
        self.faces_at(self.coords(v), v)
    }

    /// The in-grid 6-neighbours of voxel `v` at coordinates `c`.
    #[inline]
    fn faces_at(self, c: [usize; 3], v: usize) -> impl Iterator<Item = usize> {
        let stride = [1, self.n[0], self.n[0] * self.n[1]];
        (0..6).filter_map(move |f| {
            let a = f / 2;
            if f % 2 == 0 {
                (c[a] > 0).then(|| v - stride[a])
            } else {
                (c[a] + 1 < self.n[a]).then(|| v + stride[a])
            }
        })
    }

    /// Calls `f(index, coords)` for every voxel, in storage order.
    fn scan(self, mut f: impl FnMut(usize, [usize; 3])) {
        let mut v = 0;
        for k in 0..self.n[2] {
            for j in 0..self.n[1] {
                for i in 0..self.n[0] {
                    f(v, [i, j, k]);
                    v += 1;
                }
            }
        }
    }

    /// The voxels `v` (at `c`) for which `keep(v, c)` holds, in storage order.
    fn select(self, mut keep: impl FnMut(usize, [usize; 3]) -> bool) -> Vec<usize> {
        let mut out = Vec::new();
        self.scan(|v, c| {
            if keep(v, c) {
                out.push(v)
            }
        });
        out
    }
}

/// Voxel counts of every byte value.
fn counts(map: &LabelMap) -> [usize; 256] {
    let mut c = [0usize; 256];
    for &l in &map.data {
        c[l as usize] += 1;
    }
    c
}

/// Structure voxels (label > 0) with a background 6-neighbour.
fn surface(map: &LabelMap, g: Grid) -> Vec<usize> {
    g.select(|v, c| map.data[v] != 0 && g.faces_at(c, v).any(|q| map.data[q] == 0))
}

/// `touch[a][b]`: labels a and b (0..=7) are 6-adjacent somewhere.
fn contacts(map: &LabelMap, g: Grid) -> [[bool; 8]; 8] {
    let mut touch = [[false; 8]; 8];
    g.scan(|v, c| {
        let a = map.data[v] as usize;
        for q in g.faces_at(c, v) {
            let b = map.data[q] as usize;
            if a != b && a < 8 && b < 8 {
                touch[a][b] = true;
            }
        }
    });
    touch
}

/// Random boundary-voxel flips: `fraction` (e.g. 0.05) of the voxels that
/// have a 6-neighbour with another label take that neighbour's label. Models
/// the voxel-level noise of a segmentation's interfaces (partial-volume
/// voxels labelled either way). A flip that would remove a structure's last
/// voxel is skipped.
pub fn flip_boundary_voxels(map: &LabelMap, fraction: f64, rng: &mut ChaCha8Rng) -> LabelMap {
    let g = Grid::of(map);
    let mut out = map.clone();
    let boundary = g.select(|v, c| g.faces_at(c, v).any(|q| map.data[q] != map.data[v]));
    let want = (fraction.clamp(0.0, 1.0) * boundary.len() as f64).round() as usize;
    let want = want.min(boundary.len());
    let mut count = counts(map);
    for pick in sample(rng, boundary.len(), want).into_vec() {
        let v = boundary[pick];
        let own = map.data[v];
        if own != 0 && count[own as usize] <= 1 {
            continue;
        }
        let mut other = [0u8; 6];
        let mut n = 0;
        for q in g.faces(v) {
            if map.data[q] != own {
                other[n] = map.data[q];
                n += 1;
            }
        }
        let new = other[rng.gen_range(0..n)];
        out.data[v] = new;
        count[own as usize] -= 1;
        count[new as usize] += 1;
    }
    out
}

/// A background gap between two structures along a face-connected path.
struct Gap {
    voxels: [usize; MAX_GAP],
    len: usize,
    to: u8,
    /// The path's dominant axis.
    axis: usize,
}

/// A uniformly random unit vector.
fn random_unit(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let d = [0; 3].map(|_: i32| rng.gen_range(-1.0..=1.0f64));
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        if r2 > 1e-4 && r2 <= 1.0 {
            return d.map(|x| x / r2.sqrt());
        }
    }
}

/// From structure surface voxel `p`, walks a random outward ray through the
/// voxels it crosses (face-connected, Amanatides-Woo); the background
/// crossed before another structure, if that gap is 1..=MAX_GAP voxels.
fn trace_gap(map: &LabelMap, g: Grid, p: usize, rng: &mut ChaCha8Rng) -> Option<Gap> {
    let from = map.data[p];
    let mut cur = g.coords(p);
    let mut outward = [[0; 3]; 6];
    let mut n = 0;
    for d in FACES {
        if g.step(cur, d).is_some_and(|q| map.data[g.index(q)] == 0) {
            outward[n] = d;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let normal = outward[rng.gen_range(0..n)];
    let mut dir = random_unit(rng);
    if (0..3).map(|a| dir[a] * normal[a] as f64).sum::<f64>() < 0.0 {
        dir = dir.map(|x| -x);
    }
    let delta = dir.map(|x| {
        if x.abs() < 1e-12 {
            f64::INFINITY
        } else {
            1.0 / x.abs()
        }
    });
    let mut t_max = delta.map(|t| 0.5 * t);
    let axis = (0..3).max_by(|&a, &b| dir[a].abs().total_cmp(&dir[b].abs()))?;
    let mut gap = Gap {
        voxels: [0; MAX_GAP],
        len: 0,
        to: 0,
        axis,
    };
    loop {
        let a = (0..3).min_by(|&a, &b| t_max[a].total_cmp(&t_max[b]))?;
        let mut d = [0; 3];
        d[a] = if dir[a] > 0.0 { 1 } else { -1 };
        cur = g.step(cur, d)?;
        t_max[a] += delta[a];
        let v = g.index(cur);
        match map.data[v] {
            0 if gap.len < MAX_GAP => {
                gap.voxels[gap.len] = v;
                gap.len += 1;
            }
            0 => return None,
            l if l == from || gap.len == 0 => return None,
            l => {
                gap.to = l;
                return Some(gap);
            }
        }
    }
}

/// Paints the background voxels of `gap` thickened to a `thick` x `thick`
/// cross-section (perpendicular to its dominant axis) with `label`.
fn paint_bridge(
    out: &mut LabelMap,
    g: Grid,
    gap: &Gap,
    label: u8,
    thick: isize,
    rng: &mut ChaCha8Rng,
) {
    let (u, w) = ((gap.axis + 1) % 3, (gap.axis + 2) % 3);
    let su = if rng.gen_bool(0.5) { 1 } else { -1 };
    let sw = if rng.gen_bool(0.5) { 1 } else { -1 };
    for &v in &gap.voxels[..gap.len] {
        let c = g.coords(v);
        for a in 0..thick {
            for b in 0..thick {
                let mut d = [0; 3];
                d[u] = su * a;
                d[w] = sw * b;
                if let Some(q) = g.step(c, d).map(|q| g.index(q)) {
                    if out.data[q] == 0 {
                        out.data[q] = label;
                    }
                }
            }
        }
    }
}

/// `count` spurious bridges 1-3 voxels thick and a few voxels long between
/// two different structures that come within ~4 voxels of each other
/// (painted with one of the two labels), e.g. RA-Ao, LA-Myo. Models the
/// leaks of a segmentation across a thin gap of tissue or a blurred wall.
/// Pairs that do not touch yet are preferred (first half of the attempts);
/// only background is painted, so fewer bridges come out where few
/// structures are that close.
pub fn add_bridges(map: &LabelMap, count: usize, rng: &mut ChaCha8Rng) -> LabelMap {
    let g = Grid::of(map);
    let mut out = map.clone();
    let surf = surface(map, g);
    if surf.is_empty() || count == 0 {
        return out;
    }
    let mut touch = contacts(map, g);
    let attempts = 4000 * count;
    let mut made = 0;
    for attempt in 0..attempts {
        if made == count {
            break;
        }
        let p = surf[rng.gen_range(0..surf.len())];
        let Some(gap) = trace_gap(&out, g, p, rng) else {
            continue;
        };
        let (a, b) = (out.data[p] as usize, gap.to as usize);
        if attempt < attempts / 2 && a < 8 && b < 8 && touch[a][b] {
            continue;
        }
        let label = if rng.gen_bool(0.5) {
            out.data[p]
        } else {
            gap.to
        };
        let thick = rng.gen_range(1..=3);
        paint_bridge(&mut out, g, &gap, label, thick, rng);
        if a < 8 && b < 8 {
            touch[a][b] = true;
            touch[b][a] = true;
        }
        made += 1;
    }
    out
}

/// Grows `blob` to up to `target` voxels by random face steps onto voxels
/// that satisfy `ok`.
fn grow(
    g: Grid,
    blob: &mut Vec<usize>,
    target: usize,
    rng: &mut ChaCha8Rng,
    ok: impl Fn(usize) -> bool,
) {
    let mut tries = 0;
    while blob.len() < target && tries < 30 * target {
        tries += 1;
        let from = blob[rng.gen_range(0..blob.len())];
        if let Some(q) = g.neighbour(from, FACES[rng.gen_range(0..6)]) {
            if !blob.contains(&q) && ok(q) {
                blob.push(q);
            }
        }
    }
}

/// The 20 edge and corner offsets of the 26-neighbourhood.
fn diagonals() -> [[isize; 3]; 20] {
    let mut r = [[0; 3]; 20];
    let mut n = 0;
    for dz in -1..=1isize {
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                if dx.abs() + dy.abs() + dz.abs() >= 2 {
                    r[n] = [dx, dy, dz];
                    n += 1;
                }
            }
        }
    }
    r
}

/// `count` small fragments of a structure (2-20 voxels) attached to it only
/// through a voxel edge or corner (not through a face), placed in background
/// next to the structure. Models the staircase debris of thresholding and
/// interpolation: parts that are one structure in 26-connectivity but
/// separate in 6-connectivity. A fragment face-touches no structure at all.
pub fn add_edge_fragments(map: &LabelMap, count: usize, rng: &mut ChaCha8Rng) -> LabelMap {
    let g = Grid::of(map);
    let mut out = map.clone();
    let surf = surface(map, g);
    if surf.is_empty() {
        return out;
    }
    let diag = diagonals();
    let mut frag = Vec::with_capacity(20);
    let mut made = 0;
    for _ in 0..2000 * count {
        if made == count {
            break;
        }
        let p = surf[rng.gen_range(0..surf.len())];
        let label = out.data[p];
        let isolated =
            |m: &LabelMap, v: usize| m.data[v] == 0 && g.faces(v).all(|q| m.data[q] == 0);
        let Some(s) = g.neighbour(p, diag[rng.gen_range(0..diag.len())]) else {
            continue;
        };
        if !isolated(&out, s) {
            continue;
        }
        let target = rng.gen_range(2..=20);
        frag.clear();
        frag.push(s);
        grow(g, &mut frag, target, rng, |q| isolated(&out, q));
        if frag.len() < 2 {
            continue;
        }
        for &q in &frag {
            out.data[q] = label;
        }
        made += 1;
    }
    out
}

/// The offsets within Euclidean distance `r` (voxels) of the origin.
fn ball(r: isize) -> Vec<[isize; 3]> {
    let mut b = Vec::new();
    for dz in -r..=r {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy + dz * dz <= r * r {
                    b.push([dx, dy, dz]);
                }
            }
        }
    }
    b
}

/// The bounding box of the structures, grown by `margin` and clipped (the
/// whole grid if there are none).
fn foreground_box(map: &LabelMap, g: Grid, margin: usize) -> ([usize; 3], [usize; 3]) {
    let (mut lo, mut hi) = (g.n, [0; 3]);
    g.scan(|v, c| {
        if map.data[v] != 0 {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
    });
    if lo[0] > hi[0] {
        return ([0; 3], g.n.map(|n| n - 1));
    }
    let lo = lo.map(|x| x.saturating_sub(margin));
    let hi = [0, 1, 2].map(|a| (hi[a] + margin).min(g.n[a] - 1));
    (lo, hi)
}

/// `count` islands: small blobs (1-30 voxels) of a random structure label
/// placed in background away (> 3 voxels) from that structure. Models the
/// stray false positives of a segmentation network (a speck of "LV" in the
/// liver, a blob of "PA" in a lung vessel). Seeds are drawn near the heart
/// (its bounding box grown by 6 voxels).
pub fn add_islands(map: &LabelMap, count: usize, rng: &mut ChaCha8Rng) -> LabelMap {
    let g = Grid::of(map);
    let mut out = map.clone();
    let have = counts(map);
    let labels: Vec<u8> = (1..=MAX_LABEL).filter(|&l| have[l as usize] > 0).collect();
    if labels.is_empty() {
        return out;
    }
    let (lo, hi) = foreground_box(map, g, 6);
    let near = ball(ISLAND_CLEARANCE);
    let mut blob = Vec::with_capacity(30);
    let mut made = 0;
    for _ in 0..500 * count {
        if made == count {
            break;
        }
        let label = labels[rng.gen_range(0..labels.len())];
        let s = g.index([0, 1, 2].map(|a| rng.gen_range(lo[a]..=hi[a])));
        let far = |m: &LabelMap, v: usize| {
            let c = g.coords(v);
            m.data[v] == 0
                && near
                    .iter()
                    .all(|&d| g.step(c, d).is_none_or(|q| m.data[g.index(q)] != label))
        };
        if !far(&out, s) {
            continue;
        }
        let target = rng.gen_range(1..=30);
        blob.clear();
        blob.push(s);
        grow(g, &mut blob, target, rng, |q| far(&out, q));
        for &q in &blob {
            out.data[q] = label;
        }
        made += 1;
    }
    out
}

/// Per slice along `axis`: the bit set of labels 0..=7 present.
fn slice_masks(map: &LabelMap, g: Grid, axis: usize) -> Vec<u8> {
    let mut masks = vec![0u8; g.n[axis]];
    g.scan(|v, c| {
        if map.data[v] <= MAX_LABEL {
            masks[c[axis]] |= 1 << map.data[v];
        }
    });
    masks
}

/// Where to cut (in bottom-to-top slice order `masks`): the last kept
/// slice `t`, with `vessel` in slices `t` and `t + 1` and every structure
/// in slices `0..=t`; in the vessel's upper half where possible.
fn choose_cut(masks: &[u8], vessel: u8, rng: &mut ChaCha8Rng) -> Option<usize> {
    let bit = 1u8 << vessel;
    let need = masks.iter().fold(0, |m, &s| m | s) & !1;
    let lo = masks.iter().position(|&m| m & bit != 0)?;
    let hi = masks.iter().rposition(|&m| m & bit != 0)?;
    let mut kept = vec![0u8; masks.len()];
    let mut acc = 0;
    for (t, &m) in masks.iter().enumerate() {
        acc |= m;
        kept[t] = acc;
    }
    let ok = |t: &usize| masks[*t] & bit != 0 && masks[t + 1] & bit != 0 && kept[*t] & need == need;
    let upper: Vec<usize> = (lo + (hi - lo) / 2..hi).filter(ok).collect();
    let cand = if upper.is_empty() {
        (lo..hi).filter(ok).collect()
    } else {
        upper
    };
    (!cand.is_empty()).then(|| cand[rng.gen_range(0..cand.len())])
}

/// The slab `start..start + len` of `map` along `axis`, with the affine
/// shifted so that every kept voxel keeps its world position.
fn crop_axis(map: &LabelMap, axis: usize, start: usize, len: usize) -> LabelMap {
    let mut dims = map.dims;
    dims[axis] = len;
    let mut affine = map.affine;
    for r in 0..4 {
        affine[(r, 3)] += map.affine[(r, axis)] * start as f64;
    }
    let mut out = LabelMap::new(dims, affine);
    let mut off = [0; 3];
    off[axis] = start;
    let mut v = 0;
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            let row = map.index(off[0], j + off[1], k + off[2]);
            out.data[v..v + dims[0]].copy_from_slice(&map.data[row..row + dims[0]]);
            v += dims[0];
        }
    }
    out
}

/// Crops the map so that the box border cuts through a vessel (the Ao or
/// the PA, chosen by the rng): the crop removes the slab beyond a plane
/// through the vessel's upper part along one axis; the affine is updated so
/// that world positions of kept voxels are unchanged. Models a CT field of
/// view that ends inside the great vessels. The axis is the index axis
/// closest to superior (world +z), and the removed slab is its superior end;
/// the cut keeps every structure present and the vessel on both sides of
/// it, so the vessel touches the new border face. Where no such cut exists
/// for either vessel the map comes back unchanged.
pub fn crop_through_vessel(map: &LabelMap, rng: &mut ChaCha8Rng) -> LabelMap {
    if map.data.is_empty() {
        return map.clone();
    }
    let g = Grid::of(map);
    let axis = (0..3)
        .max_by(|&a, &b| {
            map.affine[(2, a)]
                .abs()
                .total_cmp(&map.affine[(2, b)].abs())
        })
        .unwrap_or(2);
    let up = map.affine[(2, axis)] >= 0.0;
    let mut masks = slice_masks(map, g, axis);
    if !up {
        masks.reverse();
    }
    let first = if rng.gen_bool(0.5) { AO } else { PA };
    for vessel in [first, AO + PA - first] {
        if let Some(t) = choose_cut(&masks, vessel, rng) {
            let n = g.n[axis];
            let start = if up { 0 } else { n - 1 - t };
            return crop_axis(map, axis, start, t + 1);
        }
    }
    map.clone()
}

/// A variant with `defect` at a default strength (the caller seeds the rng;
/// this just dispatches with sensible counts: flips 3-8 %, 3-6 bridges,
/// 5-15 fragments, 5-20 islands).
pub fn messy_variant(map: &LabelMap, defect: Defect, rng: &mut ChaCha8Rng) -> LabelMap {
    match defect {
        Defect::BoundaryFlips => {
            let fraction = rng.gen_range(0.03..=0.08);
            flip_boundary_voxels(map, fraction, rng)
        }
        Defect::Bridges => {
            let n = rng.gen_range(3..=6);
            add_bridges(map, n, rng)
        }
        Defect::EdgeFragments => {
            let n = rng.gen_range(5..=15);
            add_edge_fragments(map, n, rng)
        }
        Defect::Islands => {
            let n = rng.gen_range(5..=20);
            add_islands(map, n, rng)
        }
        Defect::VesselCrop => crop_through_vessel(map, rng),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Vector4};
    use rand::SeedableRng;

    const N: usize = 48;

    fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    /// A 48^3 heart-like map (1.5 mm voxels, k superior): LV inside a Myo
    /// shell, RV against the Myo, LA and RA above (1-3 voxel gaps to the
    /// ventricles), Ao and PA cylinders from the ventricles to k = 45.
    fn heart() -> LabelMap {
        let mut a = Matrix4::identity();
        for ax in 0..3 {
            a[(ax, ax)] = 1.5;
        }
        a[(0, 3)] = -30.0;
        a[(1, 3)] = -20.0;
        a[(2, 3)] = 10.0;
        let mut m = LabelMap::new([N; 3], a);
        let d2 = |c: [f64; 3], p: [f64; 3]| (0..3).map(|x| (p[x] - c[x]).powi(2)).sum::<f64>();
        let cyl = |cx: f64, cy: f64, p: [f64; 3]| (p[0] - cx).powi(2) + (p[1] - cy).powi(2) <= 9.0;
        for k in 0..N {
            for j in 0..N {
                for i in 0..N {
                    let p = [i as f64, j as f64, k as f64];
                    let lv = d2([20.0, 24.0, 16.0], p);
                    m.data[i + N * (j + N * k)] = if lv <= 49.0 {
                        1
                    } else if lv <= 100.0 {
                        5
                    } else if d2([33.0, 24.0, 15.0], p) <= 49.0 {
                        2
                    } else if d2([18.0, 30.0, 31.0], p) <= 25.0 {
                        3
                    } else if d2([33.0, 28.0, 29.0], p) <= 25.0 {
                        4
                    } else if cyl(22.0, 17.0, p) && (22..=45).contains(&k) {
                        6
                    } else if cyl(31.0, 18.0, p) && (17..=45).contains(&k) {
                        7
                    } else {
                        0
                    };
                }
            }
        }
        m
    }

    fn present(m: &LabelMap) -> [bool; 8] {
        let mut p = [false; 8];
        for &l in &m.data {
            assert!(l <= 7, "label {l} outside 0..=7");
            p[l as usize] = true;
        }
        p
    }

    /// Labels stay in 0..=7 and every structure of `before` is in `after`.
    fn assert_kept(before: &LabelMap, after: &LabelMap, what: &str) {
        let (b, a) = (present(before), present(after));
        for l in 1..8 {
            assert!(!b[l] || a[l], "{what}: label {l} erased");
        }
    }

    fn offsets(conn26: bool) -> Vec<[isize; 3]> {
        let mut r = Vec::new();
        for dz in -1..=1isize {
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let s = dx.abs() + dy.abs() + dz.abs();
                    if s == 1 || (conn26 && s > 1) {
                        r.push([dx, dy, dz]);
                    }
                }
            }
        }
        r
    }

    /// Number of 6- or 26-connected components of `label`.
    fn components(m: &LabelMap, label: u8, conn26: bool) -> usize {
        let g = Grid::of(m);
        let offs = offsets(conn26);
        let mut seen = vec![false; m.data.len()];
        let mut n = 0;
        for s in 0..m.data.len() {
            if m.data[s] != label || seen[s] {
                continue;
            }
            n += 1;
            seen[s] = true;
            let mut stack = vec![s];
            while let Some(v) = stack.pop() {
                for &d in &offs {
                    if let Some(q) = g.neighbour(v, d) {
                        if m.data[q] == label && !seen[q] {
                            seen[q] = true;
                            stack.push(q);
                        }
                    }
                }
            }
        }
        n
    }

    /// Label pairs (a < b) that are 6-adjacent somewhere.
    fn touching(m: &LabelMap) -> Vec<(u8, u8)> {
        let g = Grid::of(m);
        let mut t = Vec::new();
        for v in 0..m.data.len() {
            for q in g.faces(v) {
                let (a, b) = (m.data[v].min(m.data[q]), m.data[v].max(m.data[q]));
                if a != b && !t.contains(&(a, b)) {
                    t.push((a, b));
                }
            }
        }
        t
    }

    /// Indices where the maps (same dims) differ; asserts each was background.
    fn painted(before: &LabelMap, after: &LabelMap) -> Vec<usize> {
        assert_eq!(before.dims, after.dims);
        let d: Vec<usize> = (0..before.data.len())
            .filter(|&v| before.data[v] != after.data[v])
            .collect();
        for &v in &d {
            assert_eq!(before.data[v], 0, "a structure voxel was overwritten");
        }
        d
    }

    /// The 6-connected same-label blobs of painted voxels.
    fn blobs(before: &LabelMap, after: &LabelMap) -> Vec<Vec<usize>> {
        let g = Grid::of(after);
        let new = painted(before, after);
        let mut seen = vec![false; after.data.len()];
        let mut all = Vec::new();
        for &s in &new {
            if seen[s] {
                continue;
            }
            seen[s] = true;
            let (mut stack, mut blob) = (vec![s], Vec::new());
            while let Some(v) = stack.pop() {
                blob.push(v);
                for q in g.faces(v) {
                    if !seen[q] && before.data[q] == 0 && after.data[q] == after.data[s] {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
            all.push(blob);
        }
        all
    }

    fn blob_sizes(before: &LabelMap, after: &LabelMap) -> Vec<usize> {
        blobs(before, after).iter().map(Vec::len).collect()
    }

    #[test]
    fn fixture_is_heart_like() {
        let m = heart();
        assert_eq!(present(&m), [true; 8]);
        for l in 1..=7 {
            assert_eq!(components(&m, l, false), 1, "label {l}");
        }
        let t = touching(&m);
        for pair in [(1, 5), (2, 5), (5, 6), (2, 7)] {
            assert!(t.contains(&pair), "{pair:?} should touch");
        }
        for pair in [(3, 5), (6, 7), (4, 7), (2, 4)] {
            assert!(!t.contains(&pair), "{pair:?} should not touch");
        }
    }

    #[test]
    fn every_defect_keeps_all_structures() {
        let m = heart();
        for d in Defect::ALL {
            for seed in 0..4 {
                let out = messy_variant(&m, d, &mut rng(seed));
                assert_kept(&m, &out, d.name());
                assert_ne!(out, m, "{} seed {seed} changed nothing", d.name());
            }
        }
        // Heavy doses, and a structure of a single voxel.
        assert_kept(
            &m,
            &flip_boundary_voxels(&m, 1.0, &mut rng(1)),
            "flips 100 %",
        );
        assert_kept(&m, &add_bridges(&m, 40, &mut rng(1)), "40 bridges");
        // A one-voxel LA: unguarded, some seed flips it but none of its
        // neighbours to LA (p = 0.3 * 0.7^6 each).
        let mut tiny = LabelMap::new([8; 3], Matrix4::identity());
        tiny.data[..256].fill(1);
        tiny.data[4 + 8 * (4 + 8 * 5)] = 3;
        for seed in 0..200 {
            assert_kept(
                &tiny,
                &flip_boundary_voxels(&tiny, 0.3, &mut rng(seed)),
                "tiny",
            );
        }
    }

    #[test]
    fn flips_change_the_requested_fraction_of_boundary_voxels() {
        let m = heart();
        let g = Grid::of(&m);
        let boundary: Vec<bool> = (0..m.data.len())
            .map(|v| g.faces(v).any(|q| m.data[q] != m.data[v]))
            .collect();
        let nb = boundary.iter().filter(|&&b| b).count();
        for (fraction, seed) in [(0.05, 3), (0.03, 4), (0.2, 5)] {
            let out = flip_boundary_voxels(&m, fraction, &mut rng(seed));
            let changed: Vec<usize> = (0..m.data.len())
                .filter(|&v| m.data[v] != out.data[v])
                .collect();
            let want = fraction * nb as f64;
            let got = changed.len() as f64;
            assert!(
                got <= want + 1.0 && got >= 0.95 * want,
                "{got} flips for {want}"
            );
            // Spread over the map: each half (k < 24, k >= 24) gets its share.
            for half in [0..N * N * N / 2, N * N * N / 2..N * N * N] {
                let nb = half.clone().filter(|&v| boundary[v]).count() as f64;
                let got = changed.iter().filter(|v| half.contains(v)).count() as f64;
                assert!(
                    (got - fraction * nb).abs() < 0.3 * fraction * nb,
                    "{got} of {nb}"
                );
            }
            for &v in &changed {
                assert!(boundary[v]);
                assert!(
                    g.faces(v).any(|q| m.data[q] == out.data[v]),
                    "not a neighbour's label"
                );
            }
        }
        assert_eq!(flip_boundary_voxels(&m, 0.0, &mut rng(1)), m);
    }

    #[test]
    fn bridges_join_structures_that_did_not_touch() {
        let m = heart();
        let before = touching(&m);
        for seed in 0..4 {
            let out = add_bridges(&m, 4, &mut rng(seed));
            let new = painted(&m, &out);
            assert!(
                !new.is_empty() && new.len() <= 4 * MAX_GAP * 9,
                "{} voxels",
                new.len()
            );
            let fresh: Vec<(u8, u8)> = touching(&out)
                .into_iter()
                .filter(|p| p.0 > 0 && !before.contains(p))
                .collect();
            assert!(!fresh.is_empty(), "seed {seed}: no new contact");
            // Each bridge face-touches its own structure and another one.
            let g = Grid::of(&m);
            for blob in blobs(&m, &out) {
                let l = out.data[blob[0]];
                let touches = |f: &dyn Fn(u8) -> bool| {
                    blob.iter()
                        .any(|&v| g.faces(v).any(|q| m.data[q] != 0 && f(m.data[q])))
                };
                assert!(
                    touches(&|x| x == l) && touches(&|x| x != l),
                    "seed {seed}: dangling"
                );
            }
        }
    }

    #[test]
    fn edge_fragments_hang_on_by_edges_or_corners() {
        let m = heart();
        let g = Grid::of(&m);
        let (faces, all) = (offsets(false), offsets(true));
        let has = |v: usize, offs: &[[isize; 3]], l: u8| {
            offs.iter()
                .any(|&d| g.neighbour(v, d).is_some_and(|q| m.data[q] == l))
        };
        let out = add_edge_fragments(&m, 10, &mut rng(11));
        let new = painted(&m, &out);
        let sizes = blob_sizes(&m, &out);
        assert_eq!(sizes.len(), 10, "fragments {sizes:?}");
        assert!(
            sizes.iter().all(|s| (2..=20).contains(s)),
            "sizes {sizes:?}"
        );
        for &v in &new {
            assert!(
                !has(v, &faces, out.data[v]),
                "a fragment face-touches its structure"
            );
        }
        for blob in blobs(&m, &out) {
            let l = out.data[blob[0]];
            assert!(
                blob.iter().any(|&v| has(v, &all, l)),
                "fragment not attached"
            );
        }
        let mut split = false;
        for l in 1..=7 {
            assert!(
                components(&out, l, true) <= components(&m, l, true),
                "label {l} 26-split"
            );
            split |= components(&out, l, false) > components(&m, l, false);
        }
        assert!(split, "no new 6-component");
    }

    #[test]
    fn islands_are_new_components_away_from_their_structure() {
        let m = heart();
        let g = Grid::of(&m);
        let near = ball(3);
        let out = add_islands(&m, 12, &mut rng(5));
        let new = painted(&m, &out);
        let sizes = blob_sizes(&m, &out);
        assert_eq!(sizes.len(), 12, "islands {sizes:?}");
        assert!(
            sizes.iter().all(|s| (1..=30).contains(s)),
            "sizes {sizes:?}"
        );
        assert!(sizes.iter().any(|&s| s >= 5), "only specks {sizes:?}");
        for &v in &new {
            let l = out.data[v];
            let c = g.coords(v);
            let close = near
                .iter()
                .any(|&d| g.step(c, d).is_some_and(|q| m.data[g.index(q)] == l));
            assert!(!close, "island of {l} within 3 voxels of it");
        }
        let grew = (1..=7).any(|l| components(&out, l, false) > components(&m, l, false));
        assert!(grew, "no new 6-component");
    }

    /// Checks a crop of `m`: one axis shorter, kept voxels unchanged in value
    /// and world position, a vessel on the new border face and beyond it.
    /// Returns (axis, start).
    fn check_crop(m: &LabelMap, out: &LabelMap) -> (usize, usize) {
        assert_kept(m, out, "crop");
        let shrunk: Vec<usize> = (0..3).filter(|&a| out.dims[a] != m.dims[a]).collect();
        assert_eq!(shrunk.len(), 1, "dims {:?} -> {:?}", m.dims, out.dims);
        let axis = shrunk[0];
        assert!(out.dims[axis] < m.dims[axis]);
        let w0 = m.affine.try_inverse().unwrap() * out.affine * Vector4::new(0.0, 0.0, 0.0, 1.0);
        let start = w0[axis].round() as usize;
        let mut off = [0; 3];
        off[axis] = start;
        for k in 0..out.dims[2] {
            for j in 0..out.dims[1] {
                for i in 0..out.dims[0] {
                    let (p, q) = ([i, j, k], [i + off[0], j + off[1], k + off[2]]);
                    assert_eq!(out.get(i, j, k), m.get(q[0], q[1], q[2]));
                    let wp = out.affine * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    let wq = m.affine * Vector4::new(q[0] as f64, q[1] as f64, q[2] as f64, 1.0);
                    assert!((wp - wq).norm() < 1e-9, "world moved");
                }
            }
        }
        // The new border face and the first removed slice.
        let (face, gone) = if start == 0 {
            (out.dims[axis] - 1, out.dims[axis])
        } else {
            (0, start - 1)
        };
        let slice_has = |mm: &LabelMap, s: usize, l: u8| {
            let g = Grid::of(mm);
            (0..mm.data.len()).any(|v| g.coords(v)[axis] == s && mm.data[v] == l)
        };
        let cut = [AO, PA]
            .into_iter()
            .any(|l| slice_has(out, face, l) && slice_has(m, gone, l));
        assert!(cut, "no vessel cut by the new border");
        (axis, start)
    }

    #[test]
    fn crop_cuts_through_a_vessel_and_keeps_world_positions() {
        let m = heart();
        assert_eq!(
            check_crop(&m, &crop_through_vessel(&m, &mut rng(0))),
            (2, 0)
        );
        // The PA ending lower (k <= 34) than the Ao (k <= 45) tells the two
        // vessels' cuts apart: upper halves k = 25..=33 (PA), 33..=44 (Ao).
        let mut short = m.clone();
        let g = Grid::of(&short);
        for v in 0..short.data.len() {
            if short.data[v] == PA && g.coords(v)[2] > 34 {
                short.data[v] = 0;
            }
        }
        let (mut ao, mut pa) = (false, false);
        for seed in 0..12 {
            let out = crop_through_vessel(&short, &mut rng(seed));
            assert_eq!(check_crop(&short, &out), (2, 0), "superior end of k");
            let t = out.dims[2] - 1;
            assert!(
                (25..=44).contains(&t),
                "cut at k = {t} below the vessels' upper halves"
            );
            ao |= t > 33;
            pa |= t < 33;
        }
        assert!(ao && pa, "both vessels get cut over the seeds");
        // With the Ao alone, every cut lies in its upper half.
        let mut ao_only = m.clone();
        ao_only
            .data
            .iter_mut()
            .for_each(|l| *l = if *l == PA { 0 } else { *l });
        let ks: Vec<usize> = (0..m.data.len())
            .filter(|&v| m.data[v] == AO)
            .map(|v| g.coords(v)[2])
            .collect();
        let (lo, hi) = (*ks.iter().min().unwrap(), *ks.iter().max().unwrap());
        for seed in 0..12 {
            let out = crop_through_vessel(&ao_only, &mut rng(seed));
            check_crop(&ao_only, &out);
            let t = out.dims[2] - 1;
            assert!(
                t >= lo + (hi - lo) / 2 && t < hi,
                "cut at k = {t}, Ao spans {lo}..={hi}"
            );
        }
        // The same heart stored inferior-first (k mirrored, affine z flipped).
        let mut flipped = m.clone();
        for k in 0..N {
            let row = N * N;
            let src = (N - 1 - k) * row;
            flipped.data[k * row..(k + 1) * row].copy_from_slice(&m.data[src..src + row]);
        }
        flipped.affine[(2, 2)] = -1.5;
        flipped.affine[(2, 3)] = 10.0 + 1.5 * (N - 1) as f64;
        let out = crop_through_vessel(&flipped, &mut rng(2));
        let (axis, start) = check_crop(&flipped, &out);
        assert!(axis == 2 && start > 0, "removed the inferior end");
        // A structure high up (an LA blob at k = 43..44) limits the cut.
        let mut high = m.clone();
        high.data
            .iter_mut()
            .for_each(|l| *l = if *l == 3 { 0 } else { *l });
        for k in 43..45 {
            high.data[10 + N * (40 + N * k)] = 3;
        }
        for seed in 0..8 {
            let out = crop_through_vessel(&high, &mut rng(seed));
            check_crop(&high, &out);
            assert!(out.dims[2] > 43);
        }
    }

    #[test]
    fn crop_without_a_vessel_is_a_no_op() {
        let mut m = heart();
        m.data
            .iter_mut()
            .for_each(|l| *l = if *l >= AO { 0 } else { *l });
        assert_eq!(crop_through_vessel(&m, &mut rng(3)), m);
    }

    #[test]
    fn variants_use_the_default_strengths() {
        let m = heart();
        let g = Grid::of(&m);
        let nb = (0..m.data.len())
            .filter(|&v| g.faces(v).any(|q| m.data[q] != m.data[v]))
            .count() as f64;
        for seed in 0..4 {
            let out = messy_variant(&m, Defect::BoundaryFlips, &mut rng(seed));
            let flips = (0..m.data.len())
                .filter(|&v| m.data[v] != out.data[v])
                .count();
            assert!(
                (0.028 * nb..=0.081 * nb).contains(&(flips as f64)),
                "{flips} flips"
            );
            let out = messy_variant(&m, Defect::EdgeFragments, &mut rng(seed));
            assert!((5..=15).contains(&blob_sizes(&m, &out).len()));
            let out = messy_variant(&m, Defect::Islands, &mut rng(seed));
            assert!((5..=20).contains(&blob_sizes(&m, &out).len()));
        }
    }

    #[test]
    fn defects_are_deterministic_per_seed() {
        let m = heart();
        for d in Defect::ALL {
            let a = messy_variant(&m, d, &mut rng(21));
            assert_eq!(a, messy_variant(&m, d, &mut rng(21)), "{}", d.name());
            let differs = (22..26).any(|s| messy_variant(&m, d, &mut rng(s)) != a);
            assert!(differs, "{}: seed has no effect", d.name());
        }
        let names: Vec<&str> = Defect::ALL.iter().map(|d| d.name()).collect();
        assert_eq!(
            names,
            [
                "boundary_flips",
                "bridges",
                "edge_fragments",
                "islands",
                "vessel_crop"
            ]
        );
    }
}
