//! A septum labelled as clinical label sets do it: not at all. MM-WHS and
//! most clinical sets label no atrial septum and no RV wall beside the
//! aortic root; the labellers paint each pool up to the thin wall, draw it
//! as a line one voxel thick where they can see it, and paint through it
//! where they cannot, so the pools touch there.
//!
//! [`unlabel_septum`] does that to a map whose septum is a background gap
//! (the hand-cleaned phantom base): every background voxel of the gap
//! between pools `a` and `b` where the gap is at most `max_gap_mm` goes to
//! the nearer pool, except a watertight line one voxel thick between them,
//! and the line is broken within `break_mm` of where the gap was thinnest.

use crate::base::anatomy::Structure;
use crate::base::geom::{dot, norm, norm2, normalize, sub, PointGrid};
use crate::labelmap::distance::distance_within;
use crate::labelmap::LabelMap;

/// Which pool a voxel is on: the pool itself, or a gap voxel nearer to it.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Side {
    A,
    B,
    Neither,
}

/// The map with the septum between `a` and `b` painted through (see the
/// module docs); the map unchanged when the pools come no closer than
/// `max_gap_mm`.
pub fn unlabel_septum(
    map: &LabelMap,
    a: Structure,
    b: Structure,
    max_gap_mm: f64,
    break_mm: f64,
) -> LabelMap {
    let (da, db) = (
        distance_within(map, a, max_gap_mm),
        distance_within(map, b, max_gap_mm),
    );
    let gap = |v: usize| map.data[v] == 0 && f64::from(da[v] + db[v]) <= max_gap_mm;
    let side = |v: usize| match map.data[v] {
        l if l == a.label() => Side::A,
        l if l == b.label() => Side::B,
        _ if gap(v) && da[v] <= db[v] => Side::A,
        _ if gap(v) => Side::B,
        _ => Side::Neither,
    };
    let [nx, ny, nz] = map.dims;
    let strides = [1isize, nx as isize, (nx * ny) as isize];
    let mut line = vec![false; map.len()];
    let mut thinnest: Option<(f32, usize)> = None;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let v = map.index(i, j, k);
                if !gap(v) {
                    continue;
                }
                let here = side(v);
                let ijk = [i, j, k];
                // A gap voxel on A's side blocks any B-side neighbour; one on
                // B's side blocks only the pool A itself (A-side gap
                // neighbours are lines already).
                line[v] = (0..3).any(|ax| {
                    [-1isize, 1].into_iter().any(|d| {
                        let x = ijk[ax] as isize + d;
                        if x < 0 || x >= map.dims[ax] as isize {
                            return false;
                        }
                        let w = (v as isize + d * strides[ax]) as usize;
                        match here {
                            Side::A => side(w) == Side::B,
                            _ => map.data[w] == a.label(),
                        }
                    })
                });
                if line[v] && thinnest.is_none_or(|(g, _)| da[v] + db[v] < g) {
                    thinnest = Some((da[v] + db[v], v));
                }
            }
        }
    }
    let mut out = map.clone();
    let Some((_, at)) = thinnest else {
        return out;
    };
    let centre = map.voxel_world(at);
    for (v, &on_line) in line.iter().enumerate() {
        if !gap(v) {
            continue;
        }
        let p = map.voxel_world(v);
        let d2: f64 = (0..3).map(|ax| (p[ax] - centre[ax]).powi(2)).sum();
        if !on_line || d2 < break_mm * break_mm {
            out.data[v] = if side(v) == Side::A {
                a.label()
            } else {
                b.label()
            };
        }
    }
    out
}

/// The map with an opening of `radius_mm` cut through the septum between
/// pools `a` and `b` (background or myocardium between them go to the
/// nearer pool), as a defect is: at the middle of the septum's stretch
/// (where the pools are at most `max_gap_mm` apart) that lies at least
/// `radius_mm` + 5 mm from where they already touch, across the septum.
/// `None` when no such stretch exists.
pub fn cut_septal_opening(
    map: &LabelMap,
    a: Structure,
    b: Structure,
    radius_mm: f64,
    max_gap_mm: f64,
) -> Option<LabelMap> {
    let reach = max_gap_mm + radius_mm + 2.0;
    let (da, db) = (
        distance_within(map, a, reach),
        distance_within(map, b, reach),
    );
    let septal = |l: u8| l == 0 || l == Structure::Myo.label();
    let s = map.spacing().iter().cloned().fold(f64::INFINITY, f64::min);
    let clear = radius_mm + 5.0;
    let touching = PointGrid::new(crate::diagnose::septum::contact_points(map, a, b), clear);
    let middle: Vec<usize> = (0..map.len())
        .filter(|&v| {
            septal(map.data[v])
                && f64::from(da[v] + db[v]) <= max_gap_mm
                && f64::from((da[v] - db[v]).abs()) <= s
                && !touching.any_within(map.voxel_world(v), clear)
        })
        .collect();
    if middle.is_empty() {
        return None;
    }
    let mean = middle.iter().fold([0.0; 3], |m, &v| {
        let p = map.voxel_world(v);
        std::array::from_fn(|ax| m[ax] + p[ax] / middle.len() as f64)
    });
    let site = *middle.iter().min_by(|&&u, &&v| {
        norm2(sub(map.voxel_world(u), mean)).total_cmp(&norm2(sub(map.voxel_world(v), mean)))
    })?;
    let c = map.voxel_world(site);
    let axis = normalize(sub(
        nearest(map, b, site, reach)?,
        nearest(map, a, site, reach)?,
    ))?;
    let half = f64::from(da[site] + db[site]) / 2.0 + 2.0;
    let mut out = map.clone();
    for v in 0..map.len() {
        if !septal(map.data[v]) || !da[v].is_finite() || !db[v].is_finite() {
            continue;
        }
        let r = sub(map.voxel_world(v), c);
        let t = dot(r, axis);
        let radial = norm(sub(r, axis.map(|x| t * x)));
        if t.abs() <= half && radial <= radius_mm {
            out.data[v] = if da[v] <= db[v] { a.label() } else { b.label() };
        }
    }
    Some(out)
}

/// The voxel centre of `s` nearest to voxel `at`'s within `reach` mm.
fn nearest(map: &LabelMap, s: Structure, at: usize, reach: f64) -> Option<[f64; 3]> {
    let sp = map.spacing();
    let [nx, ny, _] = map.dims;
    let ijk = [at % nx, (at / nx) % ny, at / (nx * ny)];
    let p = map.voxel_world(at);
    let r: [isize; 3] = std::array::from_fn(|ax| (reach / sp[ax]).ceil() as isize);
    let mut best: Option<(f64, [f64; 3])> = None;
    for dk in -r[2]..=r[2] {
        for dj in -r[1]..=r[1] {
            for di in -r[0]..=r[0] {
                let q = [
                    ijk[0] as isize + di,
                    ijk[1] as isize + dj,
                    ijk[2] as isize + dk,
                ];
                if (0..3).any(|ax| q[ax] < 0 || q[ax] >= map.dims[ax] as isize) {
                    continue;
                }
                let v = map.index(q[0] as usize, q[1] as usize, q[2] as usize);
                if map.data[v] == s.label() {
                    let w = map.voxel_world(v);
                    let d = norm2(sub(w, p));
                    if best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, w));
                    }
                }
            }
        }
    }
    best.map(|(_, w)| w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gap_becomes_a_line_broken_where_it_was_thinnest() {
        // LA (x < 8) and RA (x >= 12) with a four-voxel background gap.
        let n = 20;
        let mut m = LabelMap::isotropic([n, n, n], 0.5, [0.0; 3]);
        for v in 0..m.len() {
            let i = v % n;
            m.data[v] = if i < 8 {
                Structure::LA.label()
            } else if i >= 12 {
                Structure::RA.label()
            } else {
                0
            };
        }
        let whole = unlabel_septum(&m, Structure::LA, Structure::RA, 3.0, 0.0);
        let areas = crate::diagnose::contact_areas(&whole);
        let (la, ra) = (
            Structure::LA.label() as usize,
            Structure::RA.label() as usize,
        );
        assert_eq!(areas[la][ra], 0.0, "the line keeps the pools apart");
        assert_eq!(whole.data.iter().filter(|&&l| l == 0).count(), n * n);
        let broken = unlabel_septum(&m, Structure::LA, Structure::RA, 3.0, 2.0);
        assert!(crate::diagnose::contact_areas(&broken)[la][ra] > 0.0);
    }
}
