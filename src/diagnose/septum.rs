//! Whether a contact between two pools across a septum is an opening in
//! the septum or a septum the map does not resolve.
//!
//! Clinical label sets (MM-WHS and most others) label no atrial septum: the
//! labellers paint each atrium up to the thin septum, and where the septum
//! is thinner than they can see the two pools touch. Such a contact lies in
//! a septum the map keeps *one voxel* thick all around it: just outside
//! the contact the pools are a single voxel apart. A defect is an opening
//! with a rim: outside it the septum has its own thickness.
//!
//! The evidence is the *rim*: the non-pool voxels (background or
//! myocardium) in the second to third voxel layers around the contact
//! ([`RING_VOXELS`]; the first layer touches both pools at any contact's
//! edge) that lie between the two pools (each within [`REACH_VOXELS`]).
//! Its *thin share* is the fraction of those voxels separating the pools by
//! one voxel only (the sum of their distances to the two pools at most
//! twice the spacing). Lengths are in voxels of the finest spacing, so the
//! rule reads a 1.25 mm phantom and a 0.5 mm CT alike.
//! The rule reads maps whose voxels are thinner than an atrial septum
//! ([`SEPTUM_MM`]); on coarser grids a septum one voxel thick is drawn as
//! thick as it is, and every contact is an opening.
//! Calibrated on the phantom base `wh.nii.gz` (never on a test heart):
//! openings of 3-20 mm cut through its septum have a thin share of
//! 0.02-0.05; its septum painted through where thinner than 4-8 mm,
//! leaving a one-voxel line broken over 2-8 mm, 0.33-0.5. A rim next to
//! other pools only (a VSD under an overriding aorta) is an opening.

use serde::Serialize;

use crate::base::anatomy::Structure;
use crate::labelmap::distance::distance_to_label;
use crate::labelmap::{Crop, LabelMap};

/// The rim: voxels farther than the first and at most this far (in voxels)
/// from the contact.
pub const RING_VOXELS: (f64, f64) = (1.5, 3.5);
/// How near (voxels) a rim voxel lies to both pools.
pub const REACH_VOXELS: f64 = 4.5;
/// A thin share at or above this: a septum the map does not resolve.
pub const UNRESOLVED_THIN_SHARE: f64 = 0.25;
/// A thin share below this: an opening with a rim. Between the two the
/// evidence cannot decide.
pub const OPENING_THIN_SHARE: f64 = 0.12;
/// Rims of fewer voxels than this are read as openings: the contact is
/// bordered by other pools (or the grid's edge), not by a septum.
const MIN_RIM_VOXELS: usize = 8;
/// About the thinnest an atrial septum is (the fossa ovalis, 1-2 mm): a
/// grid this coarse or coarser resolves every septum.
pub const SEPTUM_MM: f64 = 1.5;
/// An atrial contact larger than this (mm^2, an opening 30 mm across) is
/// wider than the openings the rim rule was calibrated on (3-20 mm, contacts
/// of 67-272 mm^2 in the default cohort's ASDs): a septum left out of the
/// labels altogether reads so too, once smoothed (a reconstruction, or a
/// labeller's soft brush) loses the one-voxel line the rim rule looks
/// for. From labels alone it is uncertain ([`SeptalContact::Wide`]).
pub const MAX_ATRIAL_OPENING_MM2: f64 = 700.0;
/// Label value marking contact voxels in the scratch copy.
const MARK: u8 = u8::MAX;

/// How a septal contact reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SeptalContact {
    /// An opening with a rim: a defect.
    Opening,
    /// A septum the map keeps one voxel thick around the contact: no defect.
    Unresolved,
    /// Neither clearly.
    Uncertain,
    /// An atrial contact wider than [`MAX_ATRIAL_OPENING_MM2`] with the
    /// septum's own thickness around it: a large defect, or a septum not
    /// labelled at all; uncertain.
    Wide,
}

/// The rim evidence of one septal contact.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RimWhy {
    pub rim_voxels: usize,
    pub thin_share: f64,
    pub reading: SeptalContact,
}

/// The rim of the contact between pools `a` and `b`; `None` when they do
/// not touch.
pub fn rim(map: &LabelMap, a: Structure, b: Structure) -> Option<RimWhy> {
    let (la, lb) = (a.label(), b.label());
    let spacing = map.spacing();
    let s = spacing.iter().cloned().fold(f64::INFINITY, f64::min);
    let reach = REACH_VOXELS * s;
    let margin =
        std::array::from_fn(|ax| ((RING_VOXELS.1 * s + reach) / spacing[ax]).ceil() as usize + 1);
    let crop = contact_box(map, la, lb, margin)?;
    let local = crop.extract(map);
    let mut marked = local.clone();
    let contact = touching_voxels(&local, la, lb);
    for &v in &contact {
        marked.data[v] = MARK;
    }
    let (da, db) = (
        distance_to_label(&local, la, reach),
        distance_to_label(&local, lb, reach),
    );
    let (inner, outer) = (RING_VOXELS.0 * s, RING_VOXELS.1 * s);
    let dk = distance_to_label(&marked, MARK, outer);
    let one_voxel = 2.0 * s * 1.01;
    let (mut rim_voxels, mut thin) = (0usize, 0usize);
    for (v, &l) in local.data.iter().enumerate() {
        let septal = l == 0 || l == Structure::Myo.label();
        let in_ring = dk[v].is_finite() && f64::from(dk[v]) > inner;
        if septal && in_ring && da[v].is_finite() && db[v].is_finite() {
            rim_voxels += 1;
            thin += (f64::from(da[v]) + f64::from(db[v]) <= one_voxel) as usize;
        }
    }
    let thin_share = if rim_voxels > 0 {
        thin as f64 / rim_voxels as f64
    } else {
        0.0
    };
    Some(RimWhy {
        rim_voxels,
        thin_share,
        reading: reading_of(rim_voxels, thin_share, s),
    })
}

fn reading_of(rim_voxels: usize, thin_share: f64, voxel_mm: f64) -> SeptalContact {
    if voxel_mm >= SEPTUM_MM || rim_voxels < MIN_RIM_VOXELS || thin_share < OPENING_THIN_SHARE {
        SeptalContact::Opening
    } else if thin_share >= UNRESOLVED_THIN_SHARE {
        SeptalContact::Unresolved
    } else {
        SeptalContact::Uncertain
    }
}

/// World positions (mm) of the voxels of either pool touching the other.
pub fn contact_points(map: &LabelMap, a: Structure, b: Structure) -> Vec<[f64; 3]> {
    touching_voxels(map, a.label(), b.label())
        .into_iter()
        .map(|v| map.voxel_world(v))
        .collect()
}

/// The least distance (mm) between two point sets; `None` if one is empty.
pub fn least_distance(p: &[[f64; 3]], q: &[[f64; 3]]) -> Option<f64> {
    use crate::base::geom::{norm2, sub};
    p.iter()
        .flat_map(|x| q.iter().map(move |y| norm2(sub(*x, *y))))
        .min_by(f64::total_cmp)
        .map(f64::sqrt)
}

/// Voxels of `a` with a face neighbour in `b` and of `b` with one in `a`.
fn touching_voxels(map: &LabelMap, a: u8, b: u8) -> Vec<usize> {
    let [nx, ny, nz] = map.dims;
    let strides = [1, nx, nx * ny];
    let mut out = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let v = map.index(i, j, k);
                let l = map.data[v];
                let other = if l == a {
                    b
                } else if l == b {
                    a
                } else {
                    continue;
                };
                let ijk = [i, j, k];
                let touches = (0..3).any(|ax| {
                    (ijk[ax] > 0 && map.data[v - strides[ax]] == other)
                        || (ijk[ax] + 1 < map.dims[ax] && map.data[v + strides[ax]] == other)
                });
                if touches {
                    out.push(v);
                }
            }
        }
    }
    out
}

/// The box of the voxels of `a` touching `b`, grown by `margin`.
fn contact_box(map: &LabelMap, a: u8, b: u8, margin: [usize; 3]) -> Option<Crop> {
    let [nx, ny, _] = map.dims;
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for v in touching_voxels(map, a, b) {
        if map.data[v] != a {
            continue;
        }
        let ijk = [v % nx, (v / nx) % ny, v / (nx * ny)];
        for ax in 0..3 {
            lo[ax] = lo[ax].min(ijk[ax]);
            hi[ax] = hi[ax].max(ijk[ax]);
        }
    }
    (lo[0] != usize::MAX).then(|| {
        let lo: [usize; 3] = std::array::from_fn(|ax| lo[ax].saturating_sub(margin[ax]));
        Crop {
            lo,
            dims: std::array::from_fn(|ax| (hi[ax] + margin[ax] + 1).min(map.dims[ax]) - lo[ax]),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// LA (x < 10) and RA (x > 10 + gap) slabs 0.5 mm voxels, joined through
    /// a square `hole` voxels across; `thin` keeps the gap one voxel wide
    /// around the hole instead of four.
    fn septum(hole: usize, gap: usize) -> LabelMap {
        let n = 30;
        let mut m = LabelMap::isotropic([n, n, n], 0.5, [0.0; 3]);
        let (la, ra) = (Structure::LA.label(), Structure::RA.label());
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let in_hole = (10..10 + hole).contains(&j) && (10..10 + hole).contains(&k);
                    let l = if i < 10 || (in_hole && i < 10 + gap / 2) {
                        la
                    } else if i >= 10 + gap || in_hole {
                        ra
                    } else {
                        0
                    };
                    let v = m.index(i, j, k);
                    m.data[v] = l;
                }
            }
        }
        m
    }

    #[test]
    fn an_opening_in_a_thick_septum_has_a_rim_and_a_one_voxel_septum_none() {
        let thick = rim(&septum(8, 4), Structure::LA, Structure::RA).unwrap();
        assert_eq!(thick.reading, SeptalContact::Opening, "{thick:?}");
        let thin = rim(&septum(8, 1), Structure::LA, Structure::RA).unwrap();
        assert_eq!(thin.reading, SeptalContact::Unresolved, "{thin:?}");
        assert!(rim(&septum(0, 4), Structure::LA, Structure::RA).is_none());
    }
}
