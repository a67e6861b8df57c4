//! Sliver removal on a conforming multi-domain mesh: Mesh_3's perturbation
//! and exudation stop at slivers whose four corners all lie on patches,
//! which neither can move. On the shipped model's templates about two
//! thirds of the cells under 10 degrees lie flat against a patch with two
//! faces on it; the rest sit across thin walls, their faces inside one
//! structure.
//!
//! Each bad cell (smallest dihedral angle under the target), worst first,
//! gets the first of these moves that raises the smallest dihedral angle of
//! the cells it replaces (the classic local moves of tetrahedral mesh
//! improvement, e.g. Klingner and Shewchuk 2007):
//! 1. **A sliver flat on a patch** (two faces on one patch, meeting at
//!    `FLAT_PATCH_DEG` or more along an edge no other patch face uses):
//!    against background it is dropped; against another structure it joins
//!    that structure, where its edge on the patch is then removed or one of
//!    its two faces there flipped. Either way the patch's two triangles are
//!    replaced by the sliver's other two faces (an edge flip on the patch),
//!    so the patch moves by at most the sliver's thickness.
//! 2. **Edge removal** of one of its edges inside one structure: the ring
//!    of cells around the edge (3 to 9) is replaced by the best
//!    triangulation of the ring's polygon (a 3-2 flip for 3).
//! 3. **A 2-3 flip** of one of its faces inside one structure.
//! 4. **Smoothing** of one of its corners that lies on no patch: towards
//!    the mean of its neighbours, then uphill on the worst angle.
//! 5. **Vertex insertion**: a new vertex inside the sliver's cavity (the
//!    cells of its structure within up to `CAVITY_LAYERS` faces of it),
//!    refilled as a fan to the cavity's boundary, patch faces unchanged.
//! 6. **A slide** of one of its patch corners within its patches where
//!    they are nearly flat (the tangent plane, or a straight junction), by
//!    at most `MAX_SLIDE` of an edge: the only move that changes a patch's
//!    shape other than by an edge flip, by at most the slide times the
//!    sine of `FLAT_SLIDE_DEG` (`max_slide_mm` reports the largest).
//! 7. **A thin sliver with every corner on a patch** (typically where three
//!    labels meet along a curved junction, where no slide is allowed) goes
//!    to a label across one of its patch faces: out of the mesh against
//!    background, or into a neighbour where an edge removal, a 2-3 flip or
//!    a vertex insertion then improves it. Its thickness is at most `THIN` of its longest
//!    edge, so the patches move by less than that; `given_away` and
//!    `given_away_mm3` report them.
//!
//! Every move keeps every structure's cells a valid, conforming and
//! positively oriented tetrahedralisation of the same region (checked:
//! positive volumes whose sum equals the replaced cells'; a slide keeps
//! every cell around the vertex positive) and keeps every old vertex.
//! Deterministic: cells are visited by (quality, index).

use serde::Serialize;

use crate::base::geom::{cross, dot, norm, normalize, sub};
use crate::mesh::quality::min_dihedral_deg;
use crate::mesh::untangle::signed_volume;
use crate::mesh::TetMesh;

/// What [`remove_slivers`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SliverRemoval {
    pub target_deg: f64,
    /// Cells under the target before and after.
    pub below_before: usize,
    pub below_after: usize,
    pub min_before_deg: f64,
    pub min_after_deg: f64,
    /// Slivers flat on a patch against background, dropped.
    pub dropped: usize,
    /// Slivers flat on an interface, moved across it (with an edge removal).
    pub moved_across: usize,
    /// Edge removals and 2-3 flips inside one structure.
    pub flips: usize,
    /// Vertices moved (none on a patch).
    pub smoothed: usize,
    /// Vertices added inside a structure.
    pub inserted: usize,
    /// Patch vertices slid within their (nearly flat) patch, and the
    /// largest slide.
    pub slid: usize,
    pub max_slide_mm: f64,
    /// Thin slivers with every corner on a patch given to a neighbouring
    /// label or dropped (move 7), and their total volume.
    pub given_away: usize,
    pub given_away_mm3: f64,
}

const DEAD: u32 = u32::MAX;
/// Largest ring an edge removal tries (429 triangulations of its polygon).
const MAX_RING: usize = 9;
const PASSES: usize = 6;
/// How flat a patch must be around a vertex that slides in it, and how far
/// (in units of the vertex's mean edge) it may slide.
const FLAT_SLIDE_DEG: f64 = 30.0;
const MAX_SLIDE: f64 = 0.25;
/// A junction is straight enough to slide along when its two edges at the
/// vertex meet at more than about 160 degrees.
const STRAIGHT_JUNCTION_COS: f64 = 0.94;
/// Face layers around a sliver that a vertex insertion may refill.
const CAVITY_LAYERS: usize = 3;
/// Uphill steps of one vertex in a smoothing move.
const CLIMB_STEPS: usize = 20;
/// A move must raise the local minimum by this much (degrees).
const GAIN_DEG: f64 = 1e-6;
/// A sliver is dropped or moved across its patch only where the patch is
/// nearly flat: its two faces on the patch meet at >= this angle.
const FLAT_PATCH_DEG: f64 = 150.0;
/// Largest thickness (smallest height over longest edge) of a sliver that
/// move 7 may give away.
const THIN: f64 = 0.2;

const FACES: [[usize; 3]; 4] = [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]];
const EDGES: [[usize; 2]; 6] = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]];

/// Removes slivers under `target_deg` where the local moves can (module
/// docs). Cells keep their order except that new ones come last.
pub fn remove_slivers(volume: &mut TetMesh, target_deg: f64) -> SliverRemoval {
    let mut w = Work::new(volume);
    let (below_before, min_before_deg) = w.census(target_deg);
    let mut r = SliverRemoval {
        target_deg,
        below_before,
        min_before_deg,
        ..SliverRemoval::default()
    };
    for _ in 0..PASSES {
        let mut bad: Vec<(f64, u32)> = (0..w.tets.len() as u32)
            .filter(|&t| w.alive(t))
            .map(|t| (w.quality(t), t))
            .filter(|&(q, _)| q < target_deg)
            .collect();
        bad.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let mut changed = 0;
        for (_, t) in bad {
            if w.alive(t) && w.quality(t) < target_deg && w.improve(t, &mut r) {
                changed += 1;
            }
        }
        if changed == 0 {
            break;
        }
    }
    (r.below_after, r.min_after_deg) = w.census(target_deg);
    w.finish(volume);
    r
}

struct Work {
    p: Vec<[f64; 3]>,
    tets: Vec<[u32; 4]>,
    regions: Vec<u8>,
    /// Live cells at each vertex.
    star: Vec<Vec<u32>>,
}

impl Work {
    fn new(volume: &TetMesh) -> Work {
        let mut star = vec![Vec::new(); volume.vertices.len()];
        for (t, c) in volume.tets.iter().enumerate() {
            for &v in c {
                star[v as usize].push(t as u32);
            }
        }
        Work {
            p: volume.vertices.clone(),
            tets: volume.tets.clone(),
            regions: volume.regions.clone(),
            star,
        }
    }

    fn finish(self, volume: &mut TetMesh) {
        let keep: Vec<usize> = (0..self.tets.len())
            .filter(|&t| self.tets[t][0] != DEAD)
            .collect();
        volume.tets = keep.iter().map(|&t| self.tets[t]).collect();
        volume.regions = keep.iter().map(|&t| self.regions[t]).collect();
        volume.vertices = self.p;
    }

    fn census(&self, target: f64) -> (usize, f64) {
        let q: Vec<f64> = (0..self.tets.len() as u32)
            .filter(|&t| self.alive(t))
            .map(|t| self.quality(t))
            .collect();
        let min = q.iter().cloned().fold(f64::INFINITY, f64::min);
        (q.iter().filter(|&&x| x < target).count(), min)
    }

    fn alive(&self, t: u32) -> bool {
        self.tets[t as usize][0] != DEAD
    }

    fn corners(&self, c: &[u32; 4]) -> [[f64; 3]; 4] {
        c.map(|v| self.p[v as usize])
    }

    fn quality(&self, t: u32) -> f64 {
        min_dihedral_deg(&self.corners(&self.tets[t as usize]))
    }

    fn volume_of(&self, c: &[u32; 4]) -> f64 {
        signed_volume(self.corners(c))
    }

    fn kill(&mut self, t: u32) {
        for v in self.tets[t as usize] {
            self.star[v as usize].retain(|&s| s != t);
        }
        self.tets[t as usize][0] = DEAD;
    }

    fn add(&mut self, c: [u32; 4], region: u8) {
        let t = self.tets.len() as u32;
        for v in c {
            self.star[v as usize].push(t);
        }
        self.tets.push(c);
        self.regions.push(region);
    }

    /// The other live cell holding all of `verts`.
    fn across(&self, t: u32, verts: &[u32]) -> Option<u32> {
        self.star[verts[0] as usize]
            .iter()
            .copied()
            .find(|&s| s != t && verts.iter().all(|v| self.tets[s as usize].contains(v)))
    }

    /// The region across face `f` of cell `t` (None: background).
    fn region_across(&self, t: u32, f: [u32; 3]) -> Option<u8> {
        self.across(t, &f).map(|s| self.regions[s as usize])
    }

    fn on_patch(&self, t: u32, f: [u32; 3]) -> bool {
        self.region_across(t, f) != Some(self.regions[t as usize])
    }

    fn face(&self, t: u32, k: usize) -> [u32; 3] {
        let c = self.tets[t as usize];
        FACES[k].map(|i| c[i])
    }

    /// Patch faces holding both `a` and `b` (an interface face once).
    fn patch_faces_on_edge(&self, a: u32, b: u32) -> usize {
        let mut found: Vec<[u32; 3]> = Vec::new();
        for &t in &self.star[a as usize] {
            for k in 0..4 {
                let mut f = self.face(t, k);
                if f.contains(&a) && f.contains(&b) && self.on_patch(t, f) {
                    f.sort_unstable();
                    if !found.contains(&f) {
                        found.push(f);
                    }
                }
            }
        }
        found.len()
    }

    /// Replaces `old` cells by `new` (all in `region`) when every new cell
    /// is positive, they fill the same volume, and their worst quality
    /// beats the old cells' worst.
    fn replace_if_better(&mut self, old: &[u32], new: &[[u32; 4]], region: u8) -> bool {
        if !self.fills(old, new) {
            return false;
        }
        let before = old
            .iter()
            .map(|&t| self.quality(t))
            .fold(f64::INFINITY, f64::min);
        let after = new
            .iter()
            .map(|c| min_dihedral_deg(&self.corners(c)))
            .fold(f64::INFINITY, f64::min);
        if after <= before + GAIN_DEG {
            return false;
        }
        for &t in old {
            self.kill(t);
        }
        for &c in new {
            self.add(c, region);
        }
        true
    }

    /// Whether `new` cells are positive and fill the volume of `old`.
    fn fills(&self, old: &[u32], new: &[[u32; 4]]) -> bool {
        let v_old: f64 = old
            .iter()
            .map(|&t| self.volume_of(&self.tets[t as usize]))
            .sum();
        let mut v_new = 0.0;
        for c in new {
            let v = self.volume_of(c);
            if v <= 1e-12 * v_old.abs() {
                return false;
            }
            v_new += v;
        }
        (v_new - v_old).abs() <= 1e-9 * v_old.abs()
    }

    fn improve(&mut self, t: u32, r: &mut SliverRemoval) -> bool {
        if let Some(moved) = self.flatten_onto_patch(t) {
            *(if moved {
                &mut r.moved_across
            } else {
                &mut r.dropped
            }) += 1;
            return true;
        }
        let c = self.tets[t as usize];
        for [i, j] in EDGES {
            if self.remove_edge(c[i], c[j]) {
                r.flips += 1;
                return true;
            }
        }
        for k in 0..4 {
            if self.flip_23(t, k) {
                r.flips += 1;
                return true;
            }
        }
        for v in c {
            if self.smooth(v) {
                r.smoothed += 1;
                return true;
            }
        }
        if self.insert_vertex(t) {
            r.inserted += 1;
            return true;
        }
        for v in c {
            if let Some(d) = self.slide(v) {
                r.slid += 1;
                r.max_slide_mm = r.max_slide_mm.max(d);
                return true;
            }
        }
        let volume = self.volume_of(&c);
        if self.give_away(t) {
            r.given_away += 1;
            r.given_away_mm3 += volume;
            return true;
        }
        false
    }

    /// Move 7 (module docs): background first, then the neighbours by
    /// label, so the choice is deterministic.
    fn give_away(&mut self, t: u32) -> bool {
        let c = self.tets[t as usize];
        if !c.iter().all(|&v| !self.patch_faces_at(v).is_empty()) || self.thickness(t) > THIN {
            return false;
        }
        let mut across: Vec<Option<u8>> = (0..4)
            .map(|k| self.face(t, k))
            .filter(|&f| self.on_patch(t, f))
            .map(|f| self.region_across(t, f))
            .collect();
        across.sort_unstable();
        across.dedup();
        let own = self.regions[t as usize];
        for n in across {
            let Some(n) = n else {
                self.kill(t);
                return true;
            };
            self.regions[t as usize] = n;
            let improved = EDGES.iter().any(|&[i, j]| self.remove_edge(c[i], c[j]))
                || (0..4).any(|k| self.flip_23(t, k))
                || self.insert_vertex(t);
            if improved {
                return true;
            }
            self.regions[t as usize] = own;
        }
        false
    }

    /// Smallest height over longest edge: 0 for a flat cell.
    fn thickness(&self, t: u32) -> f64 {
        let p = self.corners(&self.tets[t as usize]);
        let volume = signed_volume(p).abs();
        let largest_face = (0..4)
            .map(|k| {
                let [a, b, c] = FACES[k].map(|i| p[i]);
                0.5 * norm(cross(sub(b, a), sub(c, a)))
            })
            .fold(0.0, f64::max);
        let longest = EDGES
            .iter()
            .map(|&[i, j]| norm(sub(p[j], p[i])))
            .fold(0.0, f64::max);
        3.0 * volume / largest_face.max(f64::MIN_POSITIVE) / longest.max(f64::MIN_POSITIVE)
    }

    /// Move 1 (module docs). `Some(false)`: dropped against background;
    /// `Some(true)`: moved across an interface.
    fn flatten_onto_patch(&mut self, t: u32) -> Option<bool> {
        let on: Vec<usize> = (0..4)
            .filter(|&k| self.on_patch(t, self.face(t, k)))
            .collect();
        if on.len() != 2 {
            return None;
        }
        let (f0, f1) = (self.face(t, on[0]), self.face(t, on[1]));
        let across = self.region_across(t, f0);
        if across != self.region_across(t, f1) {
            return None;
        }
        // Face k is opposite corner k: the two faces share the edge (a, b)
        // of the other two corners, and the flip's new edge is (c, d).
        let c = self.tets[t as usize];
        let (cc, d) = (c[on[0]], c[on[1]]);
        let ab: Vec<u32> = (0..4).filter(|i| !on.contains(i)).map(|i| c[i]).collect();
        let (a, b) = (ab[0], ab[1]);
        if self.patch_faces_on_edge(a, b) != 2
            || self.patch_faces_on_edge(cc, d) != 0
            || self.patch_angle_deg(t, a, b) < FLAT_PATCH_DEG
        {
            return None;
        }
        match across {
            None => {
                self.kill(t);
                Some(false)
            }
            Some(n) => {
                let own = self.regions[t as usize];
                self.regions[t as usize] = n;
                if self.remove_edge(a, b) || on.iter().any(|&k| self.flip_23(t, k)) {
                    Some(true)
                } else {
                    self.regions[t as usize] = own;
                    None
                }
            }
        }
    }

    /// The dihedral angle of cell `t` at its edge (a, b), in degrees.
    fn patch_angle_deg(&self, t: u32, a: u32, b: u32) -> f64 {
        let o: Vec<[f64; 3]> = self.tets[t as usize]
            .iter()
            .filter(|&&v| v != a && v != b)
            .map(|&v| self.p[v as usize])
            .collect();
        crate::base::geom::dihedral_deg(self.p[a as usize], self.p[b as usize], o[0], o[1])
    }

    /// The cells around edge (a, b) and the ring of their other corners in
    /// cyclic order, oriented so that [a, b, r_i, r_i+1] is positive; None
    /// unless the ring is closed, all in one structure, and 3..=MAX_RING.
    fn ring(&self, a: u32, b: u32) -> Option<(Vec<u32>, Vec<u32>)> {
        let cells: Vec<u32> = self.star[a as usize]
            .iter()
            .copied()
            .filter(|&t| self.tets[t as usize].contains(&b))
            .collect();
        if cells.len() < 3 || cells.len() > MAX_RING {
            return None;
        }
        let region = self.regions[cells[0] as usize];
        if cells.iter().any(|&t| self.regions[t as usize] != region) {
            return None;
        }
        let others = |t: u32| -> [u32; 2] {
            let o: Vec<u32> = self.tets[t as usize]
                .iter()
                .copied()
                .filter(|&v| v != a && v != b)
                .collect();
            [o[0], o[1]]
        };
        let [first, mut cur] = others(cells[0]);
        let mut ring = vec![first];
        let mut used = vec![cells[0]];
        while cur != first {
            ring.push(cur);
            let next = cells
                .iter()
                .copied()
                .find(|t| !used.contains(t) && others(*t).contains(&cur))?;
            used.push(next);
            let [x, y] = others(next);
            cur = if x == cur { y } else { x };
        }
        if used.len() != cells.len() {
            return None;
        }
        if self.volume_of(&[a, b, ring[0], ring[1]]) < 0.0 {
            ring.reverse();
        }
        Some((ring, cells))
    }

    /// Move 2: edge removal with the best triangulation of the ring.
    fn remove_edge(&mut self, a: u32, b: u32) -> bool {
        let Some((ring, cells)) = self.ring(a, b) else {
            return false;
        };
        let region = self.regions[cells[0] as usize];
        let mut best: Option<(f64, Vec<[u32; 4]>)> = None;
        for tri in triangulations(ring.len()) {
            let new: Vec<[u32; 4]> = tri
                .iter()
                .flat_map(|&[i, j, k]| {
                    let (x, y, z) = (ring[i], ring[j], ring[k]);
                    [[a, x, y, z], [b, x, z, y]]
                })
                .collect();
            let q = new
                .iter()
                .map(|c| min_dihedral_deg(&self.corners(c)))
                .fold(f64::INFINITY, f64::min);
            if best.as_ref().is_none_or(|(bq, _)| q > *bq) {
                best = Some((q, new));
            }
        }
        let Some((_, new)) = best else {
            return false;
        };
        self.replace_if_better(&cells, &new, region)
    }

    /// Move 3: the face k of t and the cell across it become three cells
    /// around the edge joining their opposite corners.
    fn flip_23(&mut self, t: u32, k: usize) -> bool {
        let f = self.face(t, k);
        let Some(s) = self.across(t, &f) else {
            return false;
        };
        if self.regions[s as usize] != self.regions[t as usize] {
            return false;
        }
        let d = self.tets[t as usize][k];
        let Some(&e) = self.tets[s as usize].iter().find(|v| !f.contains(v)) else {
            return false;
        };
        // Face f is oriented outward from t (d behind it, e in front), so
        // each [d, e, f_i, f_i+1] of the new fan is positive.
        let new = [[d, e, f[0], f[1]], [d, e, f[1], f[2]], [d, e, f[2], f[0]]];
        let region = self.regions[t as usize];
        self.replace_if_better(&[t, s], &new, region)
    }

    /// Move 4: a corner on no patch moves to raise the worst cell around
    /// it: first towards its neighbours' mean, then uphill along the
    /// worst angle's numerical gradient.
    fn smooth(&mut self, v: u32) -> bool {
        let cells = self.star[v as usize].clone();
        let on_patch = cells.iter().any(|&t| {
            (0..4).any(|k| {
                let f = self.face(t, k);
                f.contains(&v) && self.on_patch(t, f)
            })
        });
        if on_patch || cells.is_empty() {
            return false;
        }
        let (mean, scale) = self.neighbour_mean(v);
        let start = self.p[v as usize];
        let before = self.worst_around(v, &cells, start);
        let f = |x: [f64; 3]| self.worst_around(v, &cells, x);
        let mut best = (start, before);
        for alpha in [1.0, 0.5, 0.25, 0.125] {
            let x = std::array::from_fn(|i| start[i] + alpha * (mean[i] - start[i]));
            let q = f(x);
            if q > best.1 {
                best = (x, q);
                break;
            }
        }
        let (x, q) = climb(&f, best, scale);
        if q > before + GAIN_DEG {
            self.p[v as usize] = x;
            return true;
        }
        false
    }

    /// Move 4b: a patch corner slides within its patches to raise the worst
    /// cell around it, by at most `MAX_SLIDE` of its edges: in the tangent
    /// plane where it lies on one patch, along the junction where it lies
    /// on a line where patches meet. Each patch there must be nearly flat
    /// (its faces' normals within `FLAT_SLIDE_DEG` of their mean, before
    /// and after), so a patch moves by at most the slide times the sine of
    /// that angle.
    fn slide(&mut self, v: u32) -> Option<f64> {
        let cells = self.star[v as usize].clone();
        let faces = self.patch_faces_at(v);
        let start = self.p[v as usize];
        let flat = |x: [f64; 3]| self.flat_patches(v, &faces, x);
        let axis = match flat(start)?.as_slice() {
            [n] => Axis::Plane(*n),
            _ => Axis::Line(self.junction_direction(v, &faces)?),
        };
        let (_, scale) = self.neighbour_mean(v);
        let before = self.worst_around(v, &cells, start);
        let f = |x: [f64; 3]| {
            let y = axis.project(start, x);
            if norm(sub(y, start)) > MAX_SLIDE * scale || flat(y).is_none() {
                return f64::NEG_INFINITY;
            }
            self.worst_around(v, &cells, y)
        };
        let (x, q) = climb(&f, (start, before), scale);
        if q <= before + GAIN_DEG {
            return None;
        }
        let y = axis.project(start, x);
        self.p[v as usize] = y;
        Some(norm(sub(y, start)))
    }

    /// The patch faces at `v`, each once (outward from its lower label),
    /// with its pair of labels (0 = background).
    fn patch_faces_at(&self, v: u32) -> Vec<([u32; 3], (u8, u8))> {
        let mut faces = Vec::new();
        for &t in &self.star[v as usize] {
            for k in 0..4 {
                let f = self.face(t, k);
                if f.contains(&v) && self.on_patch(t, f) {
                    let own = self.regions[t as usize];
                    let other = self.region_across(t, f).unwrap_or(0);
                    if own < other || other == 0 {
                        faces.push((f, (own.min(other), own.max(other))));
                    }
                }
            }
        }
        faces
    }

    /// Each patch's mean normal at `v` with `v` at `x`, when every patch
    /// there is nearly flat.
    fn flat_patches(
        &self,
        v: u32,
        faces: &[([u32; 3], (u8, u8))],
        x: [f64; 3],
    ) -> Option<Vec<[f64; 3]>> {
        let mut pairs: Vec<(u8, u8)> = faces.iter().map(|f| f.1).collect();
        pairs.sort_unstable();
        pairs.dedup();
        let cos_flat = FLAT_SLIDE_DEG.to_radians().cos();
        let mut means = Vec::new();
        for pair in pairs {
            let normals: Vec<[f64; 3]> = faces
                .iter()
                .filter(|f| f.1 == pair)
                .map(|f| {
                    let q = f.0.map(|u| if u == v { x } else { self.p[u as usize] });
                    normalize(cross(sub(q[1], q[0]), sub(q[2], q[0])))
                })
                .collect::<Option<_>>()?;
            let mean = normalize(std::array::from_fn(|i| normals.iter().map(|n| n[i]).sum()))?;
            if normals.iter().any(|&n| dot(n, mean) < cos_flat) {
                return None;
            }
            means.push(mean);
        }
        (!means.is_empty()).then_some(means)
    }

    /// The direction of the junction line through `v`: its two edges there
    /// (edges on faces of two or more patches), nearly straight.
    fn junction_direction(&self, v: u32, faces: &[([u32; 3], (u8, u8))]) -> Option<[f64; 3]> {
        let mut ends: Vec<u32> = Vec::new();
        for &(f, _) in faces {
            for u in f {
                if u != v && !ends.contains(&u) {
                    let mut pairs: Vec<(u8, u8)> = faces
                        .iter()
                        .filter(|g| g.0.contains(&u))
                        .map(|g| g.1)
                        .collect();
                    pairs.sort_unstable();
                    pairs.dedup();
                    if pairs.len() >= 2 {
                        ends.push(u);
                    }
                }
            }
        }
        let [a, b] = ends[..] else {
            return None;
        };
        let x = self.p[v as usize];
        let (da, db) = (
            normalize(sub(self.p[a as usize], x))?,
            normalize(sub(self.p[b as usize], x))?,
        );
        (dot(da, db) < -STRAIGHT_JUNCTION_COS)
            .then(|| normalize(sub(da, db)))
            .flatten()
    }

    /// Move 5: a new vertex inside the cavity of `t` and the cells across
    /// its faces inside its structure, the cavity refilled as a fan of
    /// cells from it to the cavity's boundary faces (patch faces among
    /// them, unchanged).
    fn insert_vertex(&mut self, t: u32) -> bool {
        (1..=CAVITY_LAYERS).any(|layers| self.insert_into(&self.cavity(t, layers)))
    }

    /// `t` and the cells of its structure reached from it across `layers`
    /// faces.
    fn cavity(&self, t: u32, layers: usize) -> Vec<u32> {
        let region = self.regions[t as usize];
        let mut cavity = vec![t];
        let mut front = vec![t];
        for _ in 0..layers {
            let mut next = Vec::new();
            for &c in &front {
                for k in 0..4 {
                    let f = self.face(c, k);
                    if let Some(s) = self.across(c, &f) {
                        if self.regions[s as usize] == region && !cavity.contains(&s) {
                            cavity.push(s);
                            next.push(s);
                        }
                    }
                }
            }
            front = next;
        }
        cavity
    }

    fn insert_into(&mut self, cavity: &[u32]) -> bool {
        let region = self.regions[cavity[0] as usize];
        let mut boundary: Vec<[u32; 3]> = Vec::new();
        for &c in cavity {
            for k in 0..4 {
                let f = self.face(c, k);
                if self.across(c, &f).is_none_or(|s| !cavity.contains(&s)) {
                    boundary.push(f);
                }
            }
        }
        // Every old vertex must stay on the cavity's boundary (in use).
        let on_boundary = |v: &u32| boundary.iter().any(|f| f.contains(v));
        if !cavity
            .iter()
            .all(|&c| self.tets[c as usize].iter().all(on_boundary))
        {
            return false;
        }
        let before = cavity
            .iter()
            .map(|&c| self.quality(c))
            .fold(f64::INFINITY, f64::min);
        // Each f is outward from the cavity: [f0, f2, f1, x] is positive.
        let fan = |x: [f64; 3]| {
            boundary
                .iter()
                .map(|f| {
                    let c = [
                        self.p[f[0] as usize],
                        self.p[f[2] as usize],
                        self.p[f[1] as usize],
                        x,
                    ];
                    if signed_volume(c) <= 0.0 {
                        f64::NEG_INFINITY
                    } else {
                        min_dihedral_deg(&c)
                    }
                })
                .fold(f64::INFINITY, f64::min)
        };
        let corners: Vec<[f64; 3]> = boundary
            .iter()
            .flatten()
            .map(|&v| self.p[v as usize])
            .collect();
        let n = corners.len() as f64;
        let centre = std::array::from_fn(|i| corners.iter().map(|p| p[i]).sum::<f64>() / n);
        let scale = corners.iter().map(|&p| norm(sub(p, centre))).sum::<f64>() / n;
        let (x, q) = climb(&fan, (centre, fan(centre)), scale);
        if q <= before + GAIN_DEG {
            return false;
        }
        let v = self.p.len() as u32;
        self.p.push(x);
        self.star.push(Vec::new());
        for &c in cavity {
            self.kill(c);
        }
        for f in boundary {
            self.add([f[0], f[2], f[1], v], region);
        }
        true
    }

    /// The mean of `v`'s neighbours and their mean distance from it.
    fn neighbour_mean(&self, v: u32) -> ([f64; 3], f64) {
        let (mut sum, mut dist, mut n) = ([0.0; 3], 0.0, 0.0);
        let x = self.p[v as usize];
        for &t in &self.star[v as usize] {
            for u in self.tets[t as usize] {
                if u != v {
                    let q = self.p[u as usize];
                    (0..3).for_each(|i| sum[i] += q[i]);
                    dist += norm(sub(q, x));
                    n += 1.0;
                }
            }
        }
        (sum.map(|s| s / n), dist / n)
    }

    /// The worst cell around `v` with `v` at `x` (-inf when one is not
    /// positive).
    fn worst_around(&self, v: u32, cells: &[u32], x: [f64; 3]) -> f64 {
        cells
            .iter()
            .map(|&t| {
                let c = self.tets[t as usize].map(|u| if u == v { x } else { self.p[u as usize] });
                if signed_volume(c) <= 0.0 {
                    f64::NEG_INFINITY
                } else {
                    min_dihedral_deg(&c)
                }
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// Climbs `f` from `(x, f(x))` along its numerical gradient, with steps
/// from a tenth of `scale` halving, for at most `CLIMB_STEPS` accepted
/// steps: the best point and value found.
fn climb(f: &dyn Fn([f64; 3]) -> f64, start: ([f64; 3], f64), scale: f64) -> ([f64; 3], f64) {
    let (mut x, mut now) = start;
    let h = 1e-4 * scale;
    'steps: for _ in 0..CLIMB_STEPS {
        let mut g = [0.0; 3];
        for (i, gi) in g.iter_mut().enumerate() {
            let (mut up, mut down) = (x, x);
            up[i] += h;
            down[i] -= h;
            *gi = (f(up) - f(down)) / (2.0 * h);
        }
        let Some(dir) = normalize(g) else {
            break;
        };
        let mut step = 0.1 * scale;
        while step > 1e-4 * scale {
            let y = std::array::from_fn(|i| x[i] + step * dir[i]);
            let q = f(y);
            if q > now + GAIN_DEG {
                (x, now) = (y, q);
                continue 'steps;
            }
            step *= 0.5;
        }
        break;
    }
    (x, now)
}

/// Where a sliding patch vertex may go: a plane (its normal) or a line
/// (its direction) through its start.
enum Axis {
    Plane([f64; 3]),
    Line([f64; 3]),
}

impl Axis {
    fn project(&self, start: [f64; 3], x: [f64; 3]) -> [f64; 3] {
        let d = sub(x, start);
        match *self {
            Axis::Plane(n) => {
                let t = dot(d, n);
                std::array::from_fn(|i| x[i] - t * n[i])
            }
            Axis::Line(u) => {
                let t = dot(d, u);
                std::array::from_fn(|i| start[i] + t * u[i])
            }
        }
    }
}

/// Every triangulation of a convex polygon with `n` corners (as corner
/// index triples in the polygon's order).
fn triangulations(n: usize) -> Vec<Vec<[usize; 3]>> {
    fn span(i: usize, j: usize) -> Vec<Vec<[usize; 3]>> {
        if j < i + 2 {
            return vec![Vec::new()];
        }
        let mut out = Vec::new();
        for m in i + 1..j {
            for left in span(i, m) {
                for right in span(m, j) {
                    let mut t = vec![[i, m, j]];
                    t.extend_from_slice(&left);
                    t.extend_from_slice(&right);
                    out.push(t);
                }
            }
        }
        out
    }
    span(0, n - 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygons_have_catalan_many_triangulations() {
        let counts: Vec<usize> = (3..=7).map(|n| triangulations(n).len()).collect();
        assert_eq!(counts, vec![1, 2, 5, 14, 42]);
    }

    /// Three cells around a long vertical edge, one of them a sliver: the
    /// 3-2 flip replaces them by two good cells.
    fn three_around_an_edge() -> TetMesh {
        let vertices = vec![
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [-0.5, 0.866, 0.0],
            [-0.5, -0.866, 0.0],
        ];
        let tets = oriented(&vertices, vec![[0, 1, 2, 3], [0, 1, 3, 4], [0, 1, 4, 2]]);
        TetMesh {
            vertices,
            tets,
            regions: vec![1; 3],
        }
    }

    #[test]
    fn an_edge_inside_one_structure_is_removed_when_that_helps() {
        let mut m = three_around_an_edge();
        let before: f64 = m
            .tets
            .iter()
            .map(|c| signed_volume(c.map(|v| m.vertices[v as usize])))
            .sum();
        let mut w = Work::new(&m);
        assert!(w.remove_edge(0, 1));
        w.finish(&mut m);
        assert_eq!(m.tets.len(), 2);
        let vols: Vec<f64> = m
            .tets
            .iter()
            .map(|c| signed_volume(c.map(|v| m.vertices[v as usize])))
            .collect();
        assert!(vols.iter().all(|&v| v > 0.0), "{vols:?}");
        assert!((vols.iter().sum::<f64>() - before).abs() < 1e-12);
    }

    #[test]
    fn an_edge_between_two_structures_is_kept() {
        let mut m = three_around_an_edge();
        m.regions[1] = 2;
        let mut w = Work::new(&m);
        assert!(!w.remove_edge(0, 1));
        w.finish(&mut m);
        assert_eq!(m.tets.len(), 3);
    }

    #[test]
    fn two_cells_become_three_across_their_shared_face() {
        let vertices = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.3, 0.3, -0.1],
            [0.3, 0.3, 0.1],
        ];
        let mut m = TetMesh {
            vertices,
            tets: vec![[0, 2, 1, 3], [0, 1, 2, 4]],
            regions: vec![1; 2],
        };
        assert!(all_positive(&m));
        let mut w = Work::new(&m);
        // Face 3 of [0, 2, 1, 3] is (0, 1, 2) as FACES orders it, outward.
        let flipped = w.flip_23(0, 3);
        w.finish(&mut m);
        assert!(flipped);
        assert_eq!(m.tets.len(), 3);
        assert!(all_positive(&m));
    }

    fn all_positive(m: &TetMesh) -> bool {
        m.tets
            .iter()
            .all(|c| signed_volume(c.map(|v| m.vertices[v as usize])) > 0.0)
    }

    /// `tets` with each cell's last two corners swapped where needed to
    /// make it positive.
    fn oriented(vertices: &[[f64; 3]], mut tets: Vec<[u32; 4]>) -> Vec<[u32; 4]> {
        for c in &mut tets {
            if signed_volume(c.map(|v| vertices[v as usize])) < 0.0 {
                c.swap(2, 3);
            }
        }
        tets
    }

    #[test]
    fn a_sliver_flat_on_the_outer_boundary_is_dropped() {
        // A square-based pyramid split into two cells along the diagonal
        // (1, 3), and on top a sliver whose two upper faces meet along the
        // other diagonal (0, 2), both on the outer boundary.
        let vertices = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.02],
            [0.0, 1.0, 0.0],
            [0.5, 0.5, -0.8],
        ];
        let tets = oriented(&vertices, vec![[0, 1, 3, 4], [1, 2, 3, 4], [0, 1, 2, 3]]);
        let mut m = TetMesh {
            vertices,
            tets,
            regions: vec![1; 3],
        };
        let r = remove_slivers(&mut m, 10.0);
        assert_eq!(r.dropped, 1, "{r:?}");
        assert_eq!(m.tets.len(), 2);
        assert!(r.min_after_deg > r.min_before_deg);
    }
}
