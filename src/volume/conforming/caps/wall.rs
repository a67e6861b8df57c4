//! Caps cut on a wall where a vessel enters that the map shows no free end
//! of: a segmentation that stops its pulmonary veins or its IVC at the
//! chamber, or an arterial duct that the anatomy leaves out. A disc of the
//! vessel's expected size is cut where the vessel enters: the structure's
//! boundary is shaved by a plane normal to the wall there, deep enough that
//! the cut section has the vessel's area.
//!
//! Where the vessel enters, by anatomy (RAS world frame, module docs of
//! [`super`]): the pulmonary veins on the LA's posterior wall, left and
//! right and somewhat superior; the IVC at the RA's inferior end, the SVC
//! at its superior end; the duct on the PA where it comes nearest the
//! aorta. The spot is the wall voxel farthest in that direction (nearest
//! the aorta for the duct) whose disc faces background only: nothing of
//! another structure in the cut or in its plane.

use std::collections::{HashSet, VecDeque};

use super::ends::{equivalent_radius, Grid};
use super::{ends::End, EndSkip, Vessel};
use crate::base::anatomy::Structure;
use crate::base::geom::{dot, norm, normalize, sub};
use crate::labelmap::LabelMap;

/// Expected radius of each vessel at its ostium, as a fraction of its
/// structure's equivalent radius (the sphere of its volume), so that a
/// child's heart gets a child's veins:
/// - one cap for both pulmonary veins of a side (their merged ostium):
///   adult veins are 10-20 mm across at the ostium (Kato et al.,
///   Circulation 2003;107:2004-2010), an adult LA 60-100 mL (equivalent
///   radius 24-29 mm), so the two veins' combined area is a disc of about
///   0.35 of it;
/// - the IVC 15-21 mm across at normal filling (Rudski et al., J Am Soc
///   Echocardiogr 2010;23:685-713) on an RA of 60-130 mL (25-31 mm): 0.3;
///   the SVC somewhat narrower: 0.28;
/// - the arterial duct: see [`DUCT_TO_BRANCH`]; without a branch cap,
///   0.25 of the PA's.
fn radius_fraction(v: Vessel) -> f64 {
    match v {
        Vessel::Lpv | Vessel::Rpv => 0.35,
        Vessel::Ivc => 0.3,
        Vessel::Svc => 0.28,
        _ => 0.25,
    }
}

/// The duct's radius against the narrower PA branch cap it feeds. The
/// duct of a duct-dependent pulmonary circulation is about as wide as the
/// branch arteries (both a few mm in a neonate). A cap's `radius_mm` is
/// its section's farthest point from the axis, which overstates an oblique
/// or flattened branch; 0.6 of it gives a duct of about the narrower
/// branch's section area on the shipped model's PuA template (55 against
/// 51 mm^2), meshed at the branch caps' resolution.
pub const DUCT_TO_BRANCH: f64 = 0.6;

/// Where a vessel enters its structure.
#[derive(Clone, Copy, Debug)]
enum Aim {
    /// The wall farthest from the structure's centroid along this (unit,
    /// RAS) direction.
    Outward([f64; 3]),
    /// The wall nearest this structure.
    Toward(Structure),
}

fn aim_of(v: Vessel) -> Aim {
    let dir = |d: [f64; 3]| Aim::Outward(normalize(d).expect("a nonzero direction"));
    match v {
        // Left (-x), posterior (-y), a little superior.
        Vessel::Lpv => dir([-1.0, -0.8, 0.4]),
        Vessel::Rpv => dir([1.0, -0.8, 0.4]),
        Vessel::Ivc => dir([0.0, -0.2, -1.0]),
        Vessel::Svc => dir([0.0, -0.2, 1.0]),
        _ => Aim::Toward(Structure::Ao),
    }
}

/// The vessels a wall cap can be asked for, and the one the module cuts by
/// itself (the duct of an atretic PA).
pub const WALL_VESSELS: [Vessel; 4] = [Vessel::Lpv, Vessel::Rpv, Vessel::Svc, Vessel::Ivc];

/// How many candidate spots are tried, best first (each at least a radius
/// from those tried before).
const MAX_TRIES: usize = 40;

/// The wall cap of `vessel` on `map` (module docs), of radius `radius_mm`
/// (else the vessel's expected one), or why there is none.
pub(super) fn wall_end(
    map: &LabelMap,
    vessel: Vessel,
    radius_mm: Option<f64>,
) -> Result<End, EndSkip> {
    let grid = Grid::of(map);
    let s = vessel.structure();
    let label = s.label();
    let expected = || radius_fraction(vessel) * equivalent_radius(map, s);
    let radius = radius_mm.unwrap_or_else(expected).max(2.0 * grid.h);
    let centre = super::ends::centroid(map, s);
    // How well a wall voxel fits the aim: farther along the direction, or
    // nearer the other structure.
    let g = &grid;
    let score: Box<dyn Fn(usize) -> f64 + '_> = match aim_of(vessel) {
        Aim::Outward(d) => Box::new(move |v| dot(sub(g.world(v), centre), d)),
        Aim::Toward(other) => {
            let sdf = crate::labelmap::distance::signed_distance(map, other);
            Box::new(move |v| -f64::from(sdf[v]))
        }
    };
    let mut wall: Vec<(f64, usize)> = (0..map.data.len())
        .filter(|&v| map.data[v] == label && grid.face_neighbours(v).any(|w| map.data[w] == 0))
        .map(|v| (score(v), v))
        .collect();
    wall.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut tried: Vec<[f64; 3]> = Vec::new();
    let mut last = EndSkip::TooShort;
    for &(_, v) in &wall {
        let p = grid.world(v);
        if tried.iter().any(|&q| norm(sub(p, q)) < radius) {
            continue;
        }
        if tried.len() == MAX_TRIES {
            break;
        }
        tried.push(p);
        match disc_at(map, &grid, s, v, radius, centre) {
            Ok(e) => return Ok(e),
            Err(why) => last = why,
        }
    }
    Err(last)
}

/// The voxels within `reach` mm of wall voxel `v` (a box of the grid).
fn around(grid: &Grid, v: usize, reach: f64) -> Vec<usize> {
    let s = grid.spacing();
    let c = grid.ijk(v);
    let [nx, ny, _] = grid.dims;
    let p = grid.world(v);
    let mut out = Vec::new();
    let span = |a: usize| (reach / s[a]).ceil() as usize + 1;
    let range = |a: usize| c[a].saturating_sub(span(a))..(c[a] + span(a) + 1).min(grid.dims[a]);
    for k in range(2) {
        for j in range(1) {
            for i in range(0) {
                let w = i + nx * (j + ny * k);
                if norm(sub(grid.world(w), p)) <= reach {
                    out.push(w);
                }
            }
        }
    }
    out
}

/// The disc cap on the wall at voxel `v`: the plane normal to the wall,
/// as deep as the vessel's area needs; an error when it would take
/// anything but the structure's own wall with it.
fn disc_at(
    map: &LabelMap,
    grid: &Grid,
    s: Structure,
    v: usize,
    radius: f64,
    centre: [f64; 3],
) -> Result<End, EndSkip> {
    let h = grid.h;
    let label = s.label();
    let p = grid.world(v);
    // The cut's cylinder is the disc itself, so that on a flat wall the
    // cap is a disc of the vessel's radius, sunk at least a voxel.
    let zone = radius + 0.5 * h;
    let near = around(grid, v, 2.0 * radius + zone + 2.0 * h);
    let wall: Vec<[f64; 3]> = near
        .iter()
        .copied()
        .filter(|&w| map.data[w] == label && norm(sub(grid.world(w), p)) <= radius)
        .filter(|&w| grid.face_neighbours(w).any(|x| map.data[x] == 0))
        .map(|w| grid.world(w))
        .collect();
    let (_, mut n) = super::least_squares_plane(&wall).ok_or(EndSkip::TooShort)?;
    if dot(n, sub(p, centre)) < 0.0 {
        n = n.map(|x| -x);
    }
    // Deepen the plane until the structure's section in it has the area.
    let want = std::f64::consts::PI * radius * radius;
    let placed: Vec<(f64, f64)> = near
        .iter()
        .filter(|&&w| map.data[w] == label)
        .map(|&w| super::axial(grid.world(w), p, n))
        .collect();
    let step = 0.5 * h;
    let depth = (2..=((2.0 * radius / step) as usize))
        .map(|i| i as f64 * step)
        .find(|&d| {
            let n_in = placed
                .iter()
                .filter(|(t, r)| (t + d).abs() < 0.5 * h && *r <= zone)
                .count();
            n_in as f64 * grid.voxel_mm3 / h >= want
        })
        .ok_or(EndSkip::TooShort)?;
    let e = End {
        structure: s,
        axis: n,
        origin: std::array::from_fn(|a| p[a] - depth * n[a]),
        radius_mm: radius,
        zone_radius_mm: zone,
        cut_depth_mm: depth + 3.0 * h,
    };
    clear_of_others(grid, &near, &e)?;
    own_piece_only(map, grid, &near, &e, v)?;
    Ok(e)
}

/// Nothing of another structure in the cut's cylinder, from a voxel below
/// the plane to its far end, a voxel wider than the zone: the cap must
/// face background only.
fn clear_of_others(grid: &Grid, near: &[usize], e: &End) -> Result<(), EndSkip> {
    let h = grid.h;
    match super::ends::other_in_cut(grid, near.iter().copied(), e, h, h) {
        Some((structure, t)) if t <= 0.5 * h => Err(EndSkip::WouldCut { structure }),
        Some((structure, _)) => Err(EndSkip::Touches { structure }),
        None => Ok(()),
    }
}

/// The cut takes one piece of the wall: every voxel of the structure
/// beyond the plane in the cylinder joins the wall voxel `v` within it.
fn own_piece_only(
    map: &LabelMap,
    grid: &Grid,
    near: &[usize],
    e: &End,
    v: usize,
) -> Result<(), EndSkip> {
    let label = e.structure.label();
    let cut = |w: usize| {
        let (t, r) = super::axial(grid.world(w), e.origin, e.axis);
        map.data[w] == label && t > 0.0 && t <= e.cut_depth_mm && r <= e.zone_radius_mm
    };
    let inside: Vec<usize> = near.iter().copied().filter(|&w| cut(w)).collect();
    if !cut(v) {
        return Err(EndSkip::TooShort);
    }
    let mut seen = HashSet::from([v]);
    let mut queue = VecDeque::from([v]);
    while let Some(x) = queue.pop_front() {
        for (w, _) in grid.neighbours(x) {
            if cut(w) && seen.insert(w) {
                queue.push_back(w);
            }
        }
    }
    if inside.iter().all(|w| seen.contains(w)) {
        Ok(())
    } else {
        Err(EndSkip::OwnOverlap)
    }
}
