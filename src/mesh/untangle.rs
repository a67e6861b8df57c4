//! Local repair of inverted tets after a template mesh has been deformed.
//!
//! Pushing a template tet mesh through a deformation can fold a few tets
//! (non-positive signed volume), which FEM solvers reject. [`untangle`] moves
//! free (unlocked) vertices near the folds until every tet it can reach has
//! positive volume, with the foldover-free barrier method of Garanzha,
//! Kaporin, Kudryavtseva, Protais, Ray and Sokolov 2021 ("Foldover-free maps
//! in 50 lines of code", arXiv:2102.03069):
//!
//! - per tet, J = (current edges) (rest edges)^-1 and D = det J;
//! - chi(eps, D) = (D + sqrt(eps^2 + D^2)) / 2 is a smooth positive stand-in
//!   for D, so the energy is finite even for folded tets;
//! - energy per tet: ((1 - theta) tr(J^T J) / chi^(2/3) + theta (1 + D^2) /
//!   chi) * rest volume, theta = 1/2 (shape + volume distortion);
//! - an outer loop shrinks eps as the minimum D grows, so the energy turns
//!   into a true barrier once every tet is positive; each inner problem is
//!   minimised with a small L-BFGS written here (no solver dependency).
//!
//! Locality: only vertices within a few vertex rings of a *problem* tet move.
//! A problem tet has current/rest volume ratio (= D) below [`PROBLEM_RATIO`]
//! and at least one unlocked vertex. The energy sums over the tets incident
//! to a free vertex only, so the cost follows the size of the damage, not of
//! the mesh; every other vertex keeps its exact bits. If some reachable tet
//! is still inverted after convergence, the rings are grown and the solve is
//! repeated from the improved positions.
//!
//! Everything runs sequentially in index order, so one input always gives the
//! same output bits.
//!
//! Limits: a fold whose 4 vertices are all locked cannot be repaired (it is
//! counted in [`UntangleReport::unfixable_tets`]); a patch that cannot be
//! untangled at all (a free vertex boxed in by locked ones) is given up after
//! 30 barrier updates without progress, and the rings stop growing as soon
//! as a larger region does not leave fewer folds. Tets with non-positive
//! rest volume have no reference shape and are left out of the energy. The result is foldover-free only as far as the reachable tets go;
//! the report says what is left.

use serde::{Deserialize, Serialize};

/// Volume ratio (current / rest = det J) under which a tet seeds the free
/// region: slightly positive, so nearly flat tets are repaired too.
pub const PROBLEM_RATIO: f64 = 1e-3;
/// Side of the box the local problem is scaled into (as the reference code).
const BOX_SIDE: f64 = 10.0;
/// Weight of the volume term against the shape term.
const THETA: f64 = 0.5;
/// L-BFGS stops when |g| falls below this fraction of its starting value.
const GRAD_TOL: f64 = 1e-4;
/// The outer loop stops when the energy changes relatively less than this.
const ENERGY_TOL: f64 = 1e-5;
/// Outer iterations without fewer folded tets after which a solve gives up.
const STALL_OUTER: usize = 30;
/// L-BFGS history length.
const HISTORY: usize = 8;

/// How far the repair may reach and how long it may iterate.
#[derive(Clone, Debug, PartialEq)]
pub struct UntangleOptions {
    /// Vertex rings around each problem tet that may move at first: more
    /// rings give the optimiser room, fewer keep the change local and fast.
    pub rings: usize,
    /// Cap for ring growth when a solve leaves tets inverted (the rings
    /// double up to this), so a hopeless fold cannot spread over the mesh.
    pub max_rings: usize,
    /// Cap on barrier (eps) updates per solve.
    pub max_outer: usize,
    /// Cap on L-BFGS iterations per barrier update.
    pub max_lbfgs: usize,
}

impl Default for UntangleOptions {
    /// Two rings growing to sixteen; iteration caps generous enough for
    /// badly folded patches, rarely reached on a few inverted tets.
    fn default() -> Self {
        UntangleOptions {
            rings: 2,
            max_rings: 16,
            max_outer: 100,
            max_lbfgs: 300,
        }
    }
}

/// What [`untangle`] found and did (for logs and JSON manifests).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct UntangleReport {
    /// Tets with signed volume <= 0 in the input positions.
    pub inverted_before: usize,
    /// Tets with signed volume <= 0 after the repair.
    pub inverted_after: usize,
    /// Vertices whose position changed (any bit).
    pub moved_vertices: usize,
    /// Largest vertex displacement, in input units (mm).
    pub max_move_mm: f64,
    /// Min over tets (with positive rest volume) of current / rest signed
    /// volume before the repair; 1 when there is no such tet.
    pub min_volume_ratio_before: f64,
    /// The same after the repair.
    pub min_volume_ratio_after: f64,
    /// Inverted tets whose 4 vertices are all locked: no interior move can
    /// fix them, the caller must change the locked set or the deformation.
    pub unfixable_tets: usize,
    /// Barrier (eps) updates run, over all ring-growth attempts.
    pub outer_iterations: usize,
}

impl UntangleReport {
    /// The counts of `pos` before a repair, the same "after" until one runs.
    fn before(pos: &[[f64; 3]], tets: &[[u32; 4]], rest_vol: &[f64]) -> UntangleReport {
        let (inverted, min_ratio) = volume_stats(&volumes(pos, tets), rest_vol);
        UntangleReport {
            inverted_before: inverted,
            inverted_after: inverted,
            min_volume_ratio_before: min_ratio,
            min_volume_ratio_after: min_ratio,
            ..UntangleReport::default()
        }
    }

    /// The counts after a repair, and the vertices it moved from `original`.
    fn record_after(
        &mut self,
        pos: &[[f64; 3]],
        original: &[[f64; 3]],
        tets: &[[u32; 4]],
        rest_vol: &[f64],
    ) {
        let (inverted, min_ratio) = volume_stats(&volumes(pos, tets), rest_vol);
        self.inverted_after = inverted;
        self.min_volume_ratio_after = min_ratio;
        for (p, q) in pos.iter().zip(original) {
            if p.map(f64::to_bits) != q.map(f64::to_bits) {
                self.moved_vertices += 1;
                self.max_move_mm = self.max_move_mm.max(norm(sub(*p, *q)));
            }
        }
    }
}

/// Signed volume (b-a).((c-a)x(d-a))/6 of the tet [a, b, c, d]: positive when
/// the corners are positively oriented (VTK order).
pub fn signed_volume(p: [[f64; 3]; 4]) -> f64 {
    let [a, b, c, d] = p;
    let (u, v, w) = (sub(b, a), sub(c, a), sub(d, a));
    let cr = [
        v[1] * w[2] - v[2] * w[1],
        v[2] * w[0] - v[0] * w[2],
        v[0] * w[1] - v[1] * w[0],
    ];
    (u[0] * cr[0] + u[1] * cr[1] + u[2] * cr[2]) / 6.0
}

/// Repairs inverted tets in `pos` by moving unlocked vertices near them.
///
/// `rest`: template positions (the reference shape of each tet); `pos`: the
/// pushed positions, repaired in place; `tets`: vertex indices, positively
/// oriented in `rest` (tets with non-positive rest volume are ignored by the
/// optimiser); `locked[v]`: vertex `v` must keep its exact position. Returns
/// at once, `pos` untouched, when no tet is inverted.
///
/// # Panics
/// When `rest`, `pos` and `locked` differ in length, or a tet index is out
/// of range.
pub fn untangle(
    rest: &[[f64; 3]],
    pos: &mut [[f64; 3]],
    tets: &[[u32; 4]],
    locked: &[bool],
    opts: &UntangleOptions,
) -> UntangleReport {
    assert_eq!(rest.len(), pos.len(), "rest and pos lengths differ");
    assert_eq!(locked.len(), pos.len(), "locked and pos lengths differ");
    let rest_vol = volumes(rest, tets);
    let cur_vol = volumes(pos, tets);
    let (inverted, min_ratio) = volume_stats(&cur_vol, &rest_vol);
    let mut report = UntangleReport {
        inverted_before: inverted,
        inverted_after: inverted,
        min_volume_ratio_before: min_ratio,
        min_volume_ratio_after: min_ratio,
        ..UntangleReport::default()
    };
    if inverted == 0 {
        return report;
    }
    let all_locked = |t: usize| tets[t].iter().all(|&v| locked[v as usize]);
    report.unfixable_tets = (0..tets.len())
        .filter(|&t| cur_vol[t] <= 0.0 && all_locked(t))
        .count();
    let seeds: Vec<u32> = (0..tets.len())
        .filter(|&t| {
            let ratio = cur_vol[t] / rest_vol[t];
            rest_vol[t] > 0.0 && (ratio < PROBLEM_RATIO || ratio.is_nan()) && !all_locked(t)
        })
        .map(|t| t as u32)
        .collect();
    let original = pos.to_vec();
    report.outer_iterations = grow_and_solve(rest, pos, tets, locked, &seeds, opts);
    report.record_after(pos, &original, tets, &rest_vol);
    report
}

/// Improves the cells around the `moved` vertices after a deliberate move of
/// the surface (caps made flat): the unlocked vertices within `opts.rings`
/// rings of the cells at a moved vertex minimise the same energy as
/// [`untangle`], against the rest shape, whether or not a cell is
/// inverted, so cells the move squeezed flat get their shape back. The
/// result is kept only if it leaves no more of those cells inverted.
pub fn relax_around(
    rest: &[[f64; 3]],
    pos: &mut [[f64; 3]],
    tets: &[[u32; 4]],
    locked: &[bool],
    moved: &[bool],
    opts: &UntangleOptions,
) -> UntangleReport {
    assert_eq!(rest.len(), pos.len(), "rest and pos lengths differ");
    assert_eq!(locked.len(), pos.len(), "locked and pos lengths differ");
    let rest_vol = volumes(rest, tets);
    let mut report = UntangleReport::before(pos, tets, &rest_vol);
    let seeds: Vec<u32> = (0..tets.len())
        .filter(|&t| {
            tets[t]
                .iter()
                .any(|&v| moved.get(v as usize) == Some(&true))
        })
        .map(|t| t as u32)
        .collect();
    if seeds.is_empty() {
        return report;
    }
    let vt = VertexTets::new(pos.len(), tets);
    let free = free_region(&seeds, opts.rings, &vt, tets, locked);
    let original = pos.to_vec();
    let (_, outer) = solve_region(rest, pos, tets, &vt, &free, opts);
    report.outer_iterations = outer;
    report.record_after(pos, &original, tets, &rest_vol);
    report
}

/// Solves around `seeds` with growing rings while it helps: stops when the
/// region is fixed, at `max_rings`, when the region no longer grows, or when
/// a larger region left as many folds. Returns outer iterations run.
fn grow_and_solve(
    rest: &[[f64; 3]],
    pos: &mut [[f64; 3]],
    tets: &[[u32; 4]],
    locked: &[bool],
    seeds: &[u32],
    opts: &UntangleOptions,
) -> usize {
    let vt = VertexTets::new(pos.len(), tets);
    let mut rings = opts.rings.min(opts.max_rings);
    let (mut last_free, mut last_left, mut outer) = (0, usize::MAX, 0);
    loop {
        let free = free_region(seeds, rings, &vt, tets, locked);
        if free.len() == last_free {
            return outer;
        }
        let (left, n) = solve_region(rest, pos, tets, &vt, &free, opts);
        outer += n;
        if left == 0 || left >= last_left || rings >= opts.max_rings {
            return outer;
        }
        (last_free, last_left) = (free.len(), left);
        rings = (rings * 2).max(rings + 1).min(opts.max_rings);
    }
}

/// Signed volume of every tet at positions `p`.
fn volumes(p: &[[f64; 3]], tets: &[[u32; 4]]) -> Vec<f64> {
    tets.iter().map(|t| signed_volume(corners(p, t))).collect()
}

/// Inverted tet count (signed volume <= 0) and the min current/rest volume
/// ratio over tets with positive rest volume (1 if none).
fn volume_stats(cur_vol: &[f64], rest_vol: &[f64]) -> (usize, f64) {
    let mut inverted = 0;
    let mut min_ratio = f64::INFINITY;
    for (&v, &rv) in cur_vol.iter().zip(rest_vol) {
        inverted += usize::from(v <= 0.0);
        if rv > 0.0 {
            min_ratio = min_ratio.min(v / rv);
        }
    }
    let min_ratio = if min_ratio.is_finite() {
        min_ratio
    } else {
        1.0
    };
    (inverted, min_ratio)
}

/// The tets around each vertex in compressed rows, built by counting so the
/// order (ascending tet index) never depends on hashing.
struct VertexTets {
    start: Vec<usize>,
    tets: Vec<u32>,
}

impl VertexTets {
    fn new(nverts: usize, tets: &[[u32; 4]]) -> VertexTets {
        let mut start = vec![0usize; nverts + 1];
        for t in tets {
            for &v in t {
                start[v as usize + 1] += 1;
            }
        }
        for v in 0..nverts {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut out = vec![0u32; start[nverts]];
        for (i, t) in tets.iter().enumerate() {
            for &v in t {
                out[fill[v as usize]] = i as u32;
                fill[v as usize] += 1;
            }
        }
        VertexTets { start, tets: out }
    }

    fn of(&self, v: u32) -> &[u32] {
        &self.tets[self.start[v as usize]..self.start[v as usize + 1]]
    }
}

/// The unlocked vertices within `rings` vertex rings of the seed tets (ring 0
/// = the seeds' own vertices), ascending.
fn free_region(
    seeds: &[u32],
    rings: usize,
    vt: &VertexTets,
    tets: &[[u32; 4]],
    locked: &[bool],
) -> Vec<u32> {
    let mut seen = vec![false; locked.len()];
    let mut frontier = Vec::new();
    for &t in seeds {
        for &v in &tets[t as usize] {
            if !std::mem::replace(&mut seen[v as usize], true) {
                frontier.push(v);
            }
        }
    }
    let mut region = frontier.clone();
    for _ in 0..rings {
        let mut next = Vec::new();
        for &v in &frontier {
            for &t in vt.of(v) {
                for &w in &tets[t as usize] {
                    if !std::mem::replace(&mut seen[w as usize], true) {
                        next.push(w);
                    }
                }
            }
        }
        region.extend_from_slice(&next);
        frontier = next;
    }
    region.retain(|&v| !locked[v as usize]);
    region.sort_unstable();
    region
}

/// Optimises the free vertices of one region and writes them back. Keeps the
/// result only if it does not leave more region tets inverted than before.
/// Returns (region tets left inverted, outer iterations).
fn solve_region(
    rest: &[[f64; 3]],
    pos: &mut [[f64; 3]],
    tets: &[[u32; 4]],
    vt: &VertexTets,
    free: &[u32],
    opts: &UntangleOptions,
) -> (usize, usize) {
    let patch = Patch::new(rest, pos, tets, vt, free);
    if patch.local.is_empty() {
        return (0, 0);
    }
    let count = |pos: &[[f64; 3]]| {
        let inv = |t: &&u32| signed_volume(corners(pos, &tets[**t as usize])) <= 0.0;
        patch.tet_ids.iter().filter(inv).count()
    };
    let before = count(pos);
    let saved: Vec<[f64; 3]> = free.iter().map(|&v| pos[v as usize]).collect();
    let x0 = patch.initial(pos);
    let mut x = x0.clone();
    let outer = barrier_loop(&patch, &mut x, opts);
    patch.write_back(&x, &x0, pos);
    let after = count(pos);
    if after > before {
        for (&v, &p) in free.iter().zip(&saved) {
            pos[v as usize] = p;
        }
        return (before, outer);
    }
    (after, outer)
}

/// The outer loop of Garanzha et al.: minimise at fixed eps, then shrink eps
/// from the energy decrease and the worst det J. Also stops when the count of
/// folded tets has not dropped for [`STALL_OUTER`] iterations: an infeasible
/// patch (say, one free vertex boxed in by locked ones) drives det J to 0
/// from below forever. Returns iterations run.
fn barrier_loop(patch: &Patch, x: &mut [f64], opts: &UntangleOptions) -> usize {
    let mut eps = 1.0;
    let mut g = vec![0.0; x.len()];
    let (mut best, mut stall) = (usize::MAX, 0);
    for iter in 0..opts.max_outer {
        let (e_prev, ..) = patch.eval(x, eps, &mut g);
        lbfgs(|y, gy| patch.eval(y, eps, gy).0, x, opts.max_lbfgs);
        let (e, dmin, inverted) = patch.eval(x, eps, &mut g);
        (best, stall) = if inverted < best {
            (inverted, 0)
        } else {
            (best, stall + 1)
        };
        if dmin <= 0.0 && stall >= STALL_OUTER {
            return iter + 1;
        }
        let sigma = (1.0 - e / e_prev).max(0.1);
        let mu = (1.0 - sigma) * chi(eps, dmin);
        eps = if dmin < mu {
            2.0 * (mu * (mu - dmin)).sqrt()
        } else {
            1e-10
        };
        if dmin > 0.0 && ((e_prev - e) / e).abs() < ENERGY_TOL {
            return iter + 1;
        }
    }
    opts.max_outer
}

/// The local problem, scaled into a box of side [`BOX_SIDE`]. Local vertex
/// `i < free.len()` is free vertex `free[i]` (variables `x[3i..3i+3]`); the
/// others are fixed at `fixed[i - free.len()]`.
struct Patch {
    free: Vec<u32>,
    /// Global ids of the tets in the energy (incident to a free vertex).
    tet_ids: Vec<u32>,
    /// The same tets in local vertex indices.
    local: Vec<[u32; 4]>,
    fixed: Vec<[f64; 3]>,
    /// Inverse scaled rest edge matrix per tet.
    rinv: Vec<Mat3>,
    /// Scaled rest volume per tet.
    vol: Vec<f64>,
    scale: f64,
    origin: [f64; 3],
}

impl Patch {
    fn new(
        rest: &[[f64; 3]],
        pos: &[[f64; 3]],
        tets: &[[u32; 4]],
        vt: &VertexTets,
        free: &[u32],
    ) -> Patch {
        let mut ids: Vec<u32> = free.iter().flat_map(|&v| vt.of(v)).copied().collect();
        ids.sort_unstable();
        ids.dedup();
        ids.retain(|&t| signed_volume(corners(rest, &tets[t as usize])) > 0.0);
        let mut local_of = vec![u32::MAX; pos.len()];
        let mut verts = free.to_vec();
        for (i, &v) in free.iter().enumerate() {
            local_of[v as usize] = i as u32;
        }
        let local: Vec<[u32; 4]> = ids
            .iter()
            .map(|&t| {
                tets[t as usize].map(|v| {
                    if local_of[v as usize] == u32::MAX {
                        local_of[v as usize] = verts.len() as u32;
                        verts.push(v);
                    }
                    local_of[v as usize]
                })
            })
            .collect();
        let (rest_min, side) = bbox(verts.iter().map(|&v| rest[v as usize]));
        let (origin, _) = bbox(verts.iter().map(|&v| pos[v as usize]));
        let scale = if side > 0.0 { BOX_SIDE / side } else { 1.0 };
        let fixed = verts[free.len()..]
            .iter()
            .map(|&v| sub(pos[v as usize], origin).map(|c| c * scale))
            .collect();
        let shape = |t: &u32| {
            corners(rest, &tets[*t as usize]).map(|p| sub(p, rest_min).map(|c| c * scale))
        };
        let rinv = ids
            .iter()
            .map(|t| inverse(&edge_matrix(shape(t))))
            .collect();
        let vol = ids.iter().map(|t| signed_volume(shape(t))).collect();
        Patch {
            free: free.to_vec(),
            tet_ids: ids,
            local,
            fixed,
            rinv,
            vol,
            scale,
            origin,
        }
    }

    /// The scaled free positions as the variable vector.
    fn initial(&self, pos: &[[f64; 3]]) -> Vec<f64> {
        let scaled = |v: &u32| sub(pos[*v as usize], self.origin).map(|c| c * self.scale);
        self.free.iter().flat_map(scaled).collect()
    }

    /// Unscales the variables into the free vertices of `pos`, skipping the
    /// vertices the optimiser left exactly at `x0` (so that the scaling round
    /// trip does not perturb them).
    fn write_back(&self, x: &[f64], x0: &[f64], pos: &mut [[f64; 3]]) {
        for (i, &v) in self.free.iter().enumerate() {
            let p = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
            if x[3 * i..3 * i + 3] != x0[3 * i..3 * i + 3] {
                pos[v as usize] = add(p.map(|c| c / self.scale), self.origin);
            }
        }
    }

    fn point(&self, x: &[f64], i: u32) -> [f64; 3] {
        let i = i as usize;
        match self.free.len() {
            n if i < n => [x[3 * i], x[3 * i + 1], x[3 * i + 2]],
            n => self.fixed[i - n],
        }
    }

    /// Energy at `x` for `eps`, its gradient into `grad`, min det J and the
    /// number of tets with det J <= 0.
    fn eval(&self, x: &[f64], eps: f64, grad: &mut [f64]) -> (f64, f64, usize) {
        grad.fill(0.0);
        let nfree = self.free.len();
        let (mut energy, mut dmin, mut inverted) = (0.0, f64::INFINITY, 0);
        for ((t, rinv), &vol) in self.local.iter().zip(&self.rinv).zip(&self.vol) {
            let j = mul(&edge_matrix(t.map(|i| self.point(x, i))), rinv);
            let (density, djac, det) = tet_density(&j, eps);
            energy += density * vol;
            dmin = dmin.min(det);
            inverted += usize::from(det <= 0.0);
            // dE/d(edge matrix) = dF/dJ * rinv^T; corner 0 gets minus the sum.
            let m = mul_bt(&djac, rinv);
            for (k, &i) in t.iter().enumerate() {
                if i as usize >= nfree {
                    continue;
                }
                for (r, row) in m.iter().enumerate() {
                    let gk = if k == 0 {
                        -(row[0] + row[1] + row[2])
                    } else {
                        row[k - 1]
                    };
                    grad[3 * i as usize + r] += gk * vol;
                }
            }
        }
        (energy, dmin, inverted)
    }
}

/// Per-tet energy density at Jacobian `j`, its derivative dF/dJ, and det J.
fn tet_density(j: &Mat3, eps: f64) -> (f64, Mat3, f64) {
    let det = det3(j);
    let cof = cofactor(j);
    let c1 = chi(eps, det);
    let c2 = c1.cbrt().powi(2);
    let c3 = chi_deriv(eps, det);
    let tr: f64 = j.iter().flatten().map(|a| a * a).sum();
    let f = tr / c2;
    let g = (1.0 + det * det) / c1;
    let a = (1.0 - THETA) * 2.0 / c2;
    let b = -(1.0 - THETA) * 2.0 * f * c3 / (3.0 * c1) + THETA * (2.0 * det - g * c3) / c1;
    let djac = std::array::from_fn(|r| std::array::from_fn(|c| a * j[r][c] + b * cof[r][c]));
    ((1.0 - THETA) * f + THETA * g, djac, det)
}

/// (D + sqrt(eps^2 + D^2)) / 2, in a cancellation-free form for D <= 0.
fn chi(eps: f64, d: f64) -> f64 {
    let s = (eps * eps + d * d).sqrt();
    if d > 0.0 {
        0.5 * (d + s)
    } else {
        0.5 * eps * eps / (s - d)
    }
}

/// d chi / dD = 1/2 + D / (2 sqrt(eps^2 + D^2)), cancellation-free for D < 0.
fn chi_deriv(eps: f64, d: f64) -> f64 {
    let s = (eps * eps + d * d).sqrt();
    if d >= 0.0 {
        0.5 + 0.5 * d / s
    } else {
        0.5 * eps * eps / (s * (s - d))
    }
}

/// Minimises `f` (value, gradient into its second argument) from `x` with
/// L-BFGS and a weak-Wolfe line search; stops when |g| < [`GRAD_TOL`] |g0|,
/// on no progress, or after `max_iter` iterations. Returns iterations run.
fn lbfgs(mut f: impl FnMut(&[f64], &mut [f64]) -> f64, x: &mut [f64], max_iter: usize) -> usize {
    let n = x.len();
    let mut g = vec![0.0; n];
    let mut fx = f(x, &mut g);
    let g0 = dot(&g, &g).sqrt();
    if !(fx.is_finite() && g0 > 0.0) {
        return 0;
    }
    let mut hist: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> = Default::default();
    let (mut xn, mut gn, mut d) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for iter in 0..max_iter {
        direction(&g, &hist, &mut d);
        let mut slope = dot(&g, &d);
        if slope >= 0.0 || slope.is_nan() {
            hist.clear();
            d.iter_mut().zip(&g).for_each(|(di, gi)| *di = -gi);
            slope = -dot(&g, &g);
        }
        let a0 = if hist.is_empty() {
            1.0 / (-slope).sqrt()
        } else {
            1.0
        };
        let Some(fnew) = wolfe(&mut f, x, fx, &d, slope, a0, &mut xn, &mut gn) else {
            return iter;
        };
        let s: Vec<f64> = xn.iter().zip(x.iter()).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&y, &y).sqrt() * dot(&s, &s).sqrt() {
            if hist.len() == HISTORY {
                hist.pop_front();
            }
            hist.push_back((s, y, 1.0 / sy));
        }
        x.copy_from_slice(&xn);
        g.copy_from_slice(&gn);
        let progress = fx - fnew;
        fx = fnew;
        if dot(&g, &g).sqrt() <= GRAD_TOL * g0 || progress <= 1e-15 * fx.abs() || progress.is_nan()
        {
            return iter + 1;
        }
    }
    max_iter
}

/// The L-BFGS two-loop recursion: `d = -H g` from the (s, y, 1/sy) history.
fn direction(
    g: &[f64],
    hist: &std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)>,
    d: &mut [f64],
) {
    d.iter_mut().zip(g).for_each(|(di, gi)| *di = -gi);
    let mut alpha = vec![0.0; hist.len()];
    for (k, (s, y, rho)) in hist.iter().enumerate().rev() {
        alpha[k] = rho * dot(s, d);
        d.iter_mut()
            .zip(y)
            .for_each(|(di, yi)| *di -= alpha[k] * yi);
    }
    if let Some((s, y, _)) = hist.back() {
        let gamma = dot(s, y) / dot(y, y);
        d.iter_mut().for_each(|di| *di *= gamma);
    }
    for (k, (s, y, rho)) in hist.iter().enumerate() {
        let beta = rho * dot(y, d);
        d.iter_mut()
            .zip(s)
            .for_each(|(di, si)| *di += (alpha[k] - beta) * si);
    }
}

/// Weak-Wolfe line search by bracketing (Lewis-Overton): sets `xn = x + a d`
/// and `gn` at the accepted step and returns f there, or None if no step
/// decreased f enough.
#[allow(clippy::too_many_arguments)]
fn wolfe(
    f: &mut impl FnMut(&[f64], &mut [f64]) -> f64,
    x: &[f64],
    fx: f64,
    d: &[f64],
    slope: f64,
    a0: f64,
    xn: &mut [f64],
    gn: &mut [f64],
) -> Option<f64> {
    const C1: f64 = 1e-4;
    const C2: f64 = 0.9;
    let (mut lo, mut hi, mut a) = (0.0, f64::INFINITY, a0);
    let mut step = |a: f64, xn: &mut [f64], gn: &mut [f64]| {
        xn.iter_mut()
            .zip(x.iter().zip(d))
            .for_each(|(xi, (x0, di))| *xi = x0 + a * di);
        f(xn, gn)
    };
    for _ in 0..50 {
        let fa = step(a, xn, gn);
        if fa.is_nan() || fa > fx + C1 * a * slope {
            hi = a;
        } else if dot(gn, d) < C2 * slope {
            lo = a;
        } else {
            return Some(fa);
        }
        a = if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            2.0 * lo
        };
    }
    // No Wolfe point found: fall back on the last sufficient decrease.
    (lo > 0.0).then(|| step(lo, xn, gn))
}

type Mat3 = [[f64; 3]; 3];

/// Columns p1 - p0, p2 - p0, p3 - p0.
fn edge_matrix(p: [[f64; 3]; 4]) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| p[c + 1][r] - p[0][r]))
}

fn det3(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Cofactor matrix: `d det(m) / d m[r][c]`.
fn cofactor(m: &Mat3) -> Mat3 {
    std::array::from_fn(|r| {
        let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
        std::array::from_fn(|c| {
            let (c1, c2) = ((c + 1) % 3, (c + 2) % 3);
            m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]
        })
    })
}

/// Inverse of a matrix with positive determinant (checked by the caller).
fn inverse(m: &Mat3) -> Mat3 {
    let cof = cofactor(m);
    let det = det3(m);
    std::array::from_fn(|r| std::array::from_fn(|c| cof[c][r] / det))
}

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

/// a * b^T.
fn mul_bt(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[c][k]).sum()))
}

fn corners(p: &[[f64; 3]], t: &[u32; 4]) -> [[f64; 3]; 4] {
    t.map(|i| p[i as usize])
}

/// Min corner and longest side of the bounding box of `pts`.
fn bbox(pts: impl Iterator<Item = [f64; 3]>) -> ([f64; 3], f64) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in pts {
        for ax in 0..3 {
            lo[ax] = lo[ax].min(p[ax]);
            hi[ax] = hi[ax].max(p[ax]);
        }
    }
    let side = (0..3).map(|ax| hi[ax] - lo[ax]).fold(0.0, f64::max);
    (lo, side)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Knuth's MMIX LCG: seeded test noise without a rand dependency.
    struct Lcg(u64);

    impl Lcg {
        /// Uniform in [-1, 1).
        fn sym(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    /// n^3 grid vertices at spacing 1, each cube split into the 6 Kuhn tets
    /// (conforming, positively oriented); also the boundary flags.
    fn grid(n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 4]>, Vec<bool>) {
        let id = |c: [usize; 3]| (c[0] + n * (c[1] + n * c[2])) as u32;
        let mut pts = Vec::new();
        let mut boundary = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    pts.push([i as f64, j as f64, k as f64]);
                    boundary.push([i, j, k].iter().any(|&c| c == 0 || c == n - 1));
                }
            }
        }
        let perms = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let mut tets = Vec::new();
        for k in 0..n - 1 {
            for j in 0..n - 1 {
                for i in 0..n - 1 {
                    for perm in perms {
                        let mut c = [i, j, k];
                        let mut t = [id(c); 4];
                        for (s, ax) in perm.into_iter().enumerate() {
                            c[ax] += 1;
                            t[s + 1] = id(c);
                        }
                        if signed_volume(corners(&pts, &t)) < 0.0 {
                            t.swap(1, 2);
                        }
                        tets.push(t);
                    }
                }
            }
        }
        (pts, tets, boundary)
    }

    /// A smooth bijective deformation (gradient norm well under 1) of a
    /// grid of side `l`.
    fn deform(p: [f64; 3], l: f64) -> [f64; 3] {
        let w = std::f64::consts::PI / l;
        let a = 0.04 * l;
        [
            p[0] + a * (w * p[1]).sin(),
            p[1] + a * (w * p[2] + 0.3).cos(),
            p[2] + a * (w * p[0]).sin() * (w * p[1]).cos(),
        ]
    }

    fn inverted(pos: &[[f64; 3]], tets: &[[u32; 4]]) -> usize {
        tets.iter()
            .filter(|t| signed_volume(corners(pos, t)) <= 0.0)
            .count()
    }

    fn bits(pos: &[[f64; 3]]) -> Vec<[u64; 3]> {
        pos.iter().map(|p| p.map(f64::to_bits)).collect()
    }

    /// An n^3 grid, smoothly deformed, with interior vertices `pushed` moved
    /// by the given offsets (far enough to fold tets); boundary locked.
    type Case = (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<[u32; 4]>, Vec<bool>);
    fn folded(n: usize, pushed: &[([usize; 3], [f64; 3])]) -> Case {
        let (rest, tets, locked) = grid(n);
        let l = (n - 1) as f64;
        let mut pos: Vec<[f64; 3]> = rest.iter().map(|&p| deform(p, l)).collect();
        for &(c, off) in pushed {
            let v = c[0] + n * (c[1] + n * c[2]);
            assert!(!locked[v]);
            pos[v] = add(pos[v], off);
        }
        (rest, pos, tets, locked)
    }

    #[test]
    fn gradient_matches_central_differences() {
        let (rest, tets, _) = grid(4);
        let mut rng = Lcg(7);
        let pos: Vec<[f64; 3]> = rest
            .iter()
            .map(|p| p.map(|c| c + 0.45 * rng.sym()))
            .collect();
        assert!(inverted(&pos, &tets) > 0, "want folded tets in the check");
        let vt = VertexTets::new(rest.len(), &tets);
        let free: Vec<u32> = (0..rest.len() as u32).filter(|v| v % 3 != 0).collect();
        let patch = Patch::new(&rest, &pos, &tets, &vt, &free);
        let x = patch.initial(&pos);
        let mut g = vec![0.0; x.len()];
        let mut scratch = vec![0.0; x.len()];
        for eps in [1.0, 0.05] {
            patch.eval(&x, eps, &mut g);
            let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let h = 1e-6;
            for i in 0..x.len() {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += h;
                xm[i] -= h;
                let ep = patch.eval(&xp, eps, &mut scratch).0;
                let em = patch.eval(&xm, eps, &mut scratch).0;
                let fd = (ep - em) / (2.0 * h);
                let err = (fd - g[i]).abs();
                assert!(
                    err <= 1e-6 * gmax,
                    "eps {eps} var {i}: analytic {} vs fd {fd}",
                    g[i]
                );
            }
        }
    }

    #[test]
    fn repairs_folded_grid_locally() {
        let n = 12;
        let pushes = [
            ([2, 2, 2], [1.5, 0.2, 0.0]),
            ([3, 4, 2], [0.0, -1.4, 0.3]),
            ([2, 3, 4], [0.2, 0.0, 1.3]),
        ];
        let (rest, mut pos, tets, locked) = folded(n, &pushes);
        let input = pos.clone();
        let before = inverted(&pos, &tets);
        assert!(before >= 5, "only {before} folded tets");
        let opts = UntangleOptions {
            max_rings: 4,
            ..UntangleOptions::default()
        };
        let report = untangle(&rest, &mut pos, &tets, &locked, &opts);
        assert_eq!(report.inverted_before, before);
        assert_eq!(report.inverted_after, 0);
        assert_eq!(inverted(&pos, &tets), 0);
        assert!(report.min_volume_ratio_before <= 0.0);
        assert!(report.min_volume_ratio_after > 0.0);
        assert_eq!(report.unfixable_tets, 0);
        // The largest region the repair may touch: max_rings around seeds.
        let rest_vol: Vec<f64> = tets
            .iter()
            .map(|t| signed_volume(corners(&rest, t)))
            .collect();
        let seeds: Vec<u32> = (0..tets.len() as u32)
            .filter(|&t| {
                let t = t as usize;
                signed_volume(corners(&input, &tets[t])) / rest_vol[t] < PROBLEM_RATIO
            })
            .collect();
        let vt = VertexTets::new(pos.len(), &tets);
        let region = free_region(&seeds, opts.max_rings, &vt, &tets, &locked);
        let interior = locked.iter().filter(|&&l| !l).count();
        assert!(region.len() < interior, "region covers the whole mesh");
        let (now, was) = (bits(&pos), bits(&input));
        let mut moved = 0;
        for v in 0..pos.len() {
            if now[v] != was[v] {
                moved += 1;
                assert!(!locked[v], "locked vertex {v} moved");
                assert!(region.binary_search(&(v as u32)).is_ok(), "{v} moved");
            }
        }
        assert!(moved > 0);
        assert_eq!(report.moved_vertices, moved);
        assert!(report.max_move_mm > 0.0 && report.outer_iterations > 0);
    }

    #[test]
    fn reports_tets_with_all_vertices_locked() {
        let (rest, tets, mut locked) = grid(6);
        let mut pos = rest.clone();
        let t = *tets
            .iter()
            .find(|t| t.iter().all(|&v| !locked[v as usize]))
            .unwrap();
        for &v in &t {
            locked[v as usize] = true;
        }
        // Reflect corner 0 through the plane of the other three.
        let [a, b, c, d] = corners(&pos, &t);
        let nrm = {
            let (u, w) = (sub(c, b), sub(d, b));
            let cr = [
                u[1] * w[2] - u[2] * w[1],
                u[2] * w[0] - u[0] * w[2],
                u[0] * w[1] - u[1] * w[0],
            ];
            cr.map(|x| x / norm(cr))
        };
        let h = dot(&sub(a, b), &nrm);
        pos[t[0] as usize] = sub(a, nrm.map(|x| 2.0 * h * x));
        assert!(signed_volume(corners(&pos, &t)) < 0.0);
        let input = pos.clone();
        let report = untangle(&rest, &mut pos, &tets, &locked, &UntangleOptions::default());
        assert!(report.unfixable_tets >= 1);
        assert!(report.inverted_after >= report.unfixable_tets);
        assert!(signed_volume(corners(&pos, &t)) < 0.0);
        for v in 0..pos.len() {
            if locked[v] {
                assert_eq!(bits(&pos[v..=v]), bits(&input[v..=v]));
            }
        }
        // Everything locked: nothing can move, every fold is unfixable.
        let mut pos2 = input.clone();
        let all = vec![true; pos.len()];
        let r2 = untangle(&rest, &mut pos2, &tets, &all, &UntangleOptions::default());
        assert_eq!(bits(&pos2), bits(&input));
        assert_eq!(r2.moved_vertices, 0);
        assert_eq!(r2.unfixable_tets, r2.inverted_before);
        assert_eq!(r2.inverted_after, r2.inverted_before);
    }

    #[test]
    fn leaves_valid_mesh_untouched() {
        let (rest, mut pos, tets, locked) = folded(6, &[]);
        let input = bits(&pos);
        let report = untangle(&rest, &mut pos, &tets, &locked, &UntangleOptions::default());
        assert_eq!(report.inverted_before, 0);
        assert_eq!(report.moved_vertices, 0);
        assert_eq!(report.outer_iterations, 0);
        assert_eq!(bits(&pos), input);
    }

    #[test]
    fn is_deterministic() {
        let pushes = [([2, 2, 2], [1.5, 0.2, 0.0]), ([3, 3, 2], [0.0, -1.3, 0.2])];
        let (rest, pos0, tets, locked) = folded(6, &pushes);
        assert!(inverted(&pos0, &tets) > 0);
        let run = || {
            let mut pos = pos0.clone();
            let r = untangle(&rest, &mut pos, &tets, &locked, &UntangleOptions::default());
            (bits(&pos), format!("{r:?}"))
        };
        assert_eq!(run(), run());
    }

    /// Timing on a ~50k-tet grid with about ten folded tets (run with
    /// `--release --nocapture` for a meaningful number): the best of three
    /// runs, which must also agree bit for bit.
    #[test]
    fn timing_50k_tets() {
        let pushes = [
            ([10, 10, 10], [1.2, 0.0, 0.0]),
            ([5, 14, 8], [0.0, 0.3, -1.1]),
        ];
        let (rest, pos0, tets, locked) = folded(21, &pushes);
        let before = inverted(&pos0, &tets);
        assert!((8..=20).contains(&before), "{before} folded tets");
        let mut best = f64::INFINITY;
        let mut results = Vec::new();
        for _ in 0..3 {
            let mut pos = pos0.clone();
            let t0 = std::time::Instant::now();
            let report = untangle(&rest, &mut pos, &tets, &locked, &UntangleOptions::default());
            best = best.min(t0.elapsed().as_secs_f64());
            assert_eq!(report.inverted_after, 0);
            results.push((bits(&pos), format!("{report:?}")));
        }
        assert!(results.windows(2).all(|w| w[0] == w[1]));
        println!(
            "untangle: {} tets, {before} inverted -> 0, {}, best of 3: {:.1} ms",
            tets.len(),
            results[0].1,
            best * 1e3
        );
    }
}
