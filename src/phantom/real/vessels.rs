//! Where a segmentation stops its vessels. How far a labeller follows the
//! caval veins, the pulmonary veins and the great arteries away from the
//! heart is a choice of the label protocol, not anatomy: one data set's RA
//! carries long caval stubs, another's stops at the junction. The base's
//! stubs are long (a CFD template), so a population cohort shortens each
//! free vessel end on its own, from none of it to [`MAX_TRIM_MM`], and
//! never past where the vessel widens into its chamber.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::base::anatomy::Structure;
use crate::labelmap::LabelMap;
use crate::volume::conforming::caps::{find_caps, Cap, Vessel};

/// Longest stretch (mm) of a vessel a subject's labels may stop short of
/// the base's end.
pub const MAX_TRIM_MM: f64 = 20.0;
/// Tube (mm) kept between a trimmed end and where the vessel widens: a
/// branch the cap search still finds as one (its persistence, 8 mm, and
/// 2 more), so a trimmed end is capped where it stops.
const KEEP_MM: f64 = 10.0;
/// A slab whose cross-section is this many times the end's is the chamber.
const WIDENING: f64 = 1.5;
/// Where (mm) a trimmed end's cap may lie against where the trim put it:
/// up to 3 mm short of it, up to 6 beyond (the cap search cuts where the
/// cross-section is full, deeper where the vessel flares).
pub const CAP_WINDOW_MM: (f64, f64) = (3.0, 6.0);

/// One vessel end moved towards the heart.
#[derive(Clone, Debug, Serialize)]
pub struct Trim {
    /// The cap's name (`SVC`, `PA_left`, ...).
    pub vessel: String,
    /// How far the end moved (mm).
    pub trim_mm: f64,
    /// The straight tube before the vessel widens (mm): the most it could.
    pub tube_mm: f64,
}

/// Each free end shortened by a uniform share of its tube (at most
/// [`MAX_TRIM_MM`]); returns the new map and what moved. A trim after
/// which the cap search no longer finds that end where it now stops (a
/// plane that would cut a neighbour, a branch too short to be one) is
/// halved, up to [`ROUNDS`] times, then undone, so the mesher caps every
/// vessel where its labels end. Deterministic in `rng`: one draw per end,
/// in the caps' order.
pub fn trim_vessel_ends(map: &LabelMap, rng: &mut ChaCha8Rng) -> (LabelMap, Vec<Trim>) {
    let caps = find_caps(map).caps;
    let mut trims: Vec<(Trim, &Cap)> = Vec::new();
    for cap in caps.iter().filter(|c| c.id.vessel != Vessel::Duct) {
        let tube_mm = tube_length(&structure_voxels(map, cap.structure()), cap);
        let share: f64 = rng.gen_range(0.0..1.0);
        let trim_mm = share * (tube_mm - KEEP_MM).clamp(0.0, MAX_TRIM_MM);
        let vessel = cap.name.clone();
        trims.push((
            Trim {
                vessel,
                trim_mm,
                tube_mm,
            },
            cap,
        ));
    }
    for _ in 0..ROUNDS {
        trims.retain(|t| t.0.trim_mm >= 1.0);
        let out = apply(map, &trims);
        let found = find_caps(&out).caps;
        let mut all_found = true;
        for (t, cap) in &mut trims {
            if !capped_where_trimmed(cap, t.trim_mm, &found) {
                t.trim_mm /= 2.0;
                all_found = false;
            }
        }
        if all_found {
            return (out, trims.into_iter().map(|t| t.0).collect());
        }
    }
    (map.clone(), Vec::new())
}

/// Tries of [`trim_vessel_ends`], each halving the trims whose end the
/// cap search did not find.
const ROUNDS: usize = 3;

/// `map` with the voxels of each cap's structure inside its cylinder from
/// `trim_mm` below its plane to the end set to background.
fn apply(map: &LabelMap, trims: &[(Trim, &Cap)]) -> LabelMap {
    let mut out = map.clone();
    for (t, cap) in trims {
        let label = cap.structure().label();
        for v in 0..map.len() {
            if map.data[v] == label {
                let (h, r) = cap.place(map.voxel_world(v));
                if h > -t.trim_mm && h <= cap.cut_depth_mm && r <= cap.zone_radius_mm {
                    out.data[v] = 0;
                }
            }
        }
    }
    out
}

/// Whether `found` caps `old`'s vessel (by name) nearer the heart by
/// about `trim_mm` along `old`'s axis ([`CAP_WINDOW_MM`]).
fn capped_where_trimmed(old: &Cap, trim_mm: f64, found: &[Cap]) -> bool {
    let (below, above) = CAP_WINDOW_MM;
    found.iter().any(|c| {
        let inwards = -old.place(c.origin).0;
        c.name == old.name && inwards >= trim_mm - below && inwards <= trim_mm + above
    })
}

/// The voxels of `s`, with their world positions.
fn structure_voxels(map: &LabelMap, s: Structure) -> Vec<(usize, [f64; 3])> {
    (0..map.len())
        .filter(|&v| map.data[v] == s.label())
        .map(|v| (v, map.voxel_world(v)))
        .collect()
}

/// How far (mm) the vessel runs inwards from its end as a tube: 1 mm slabs
/// of its voxels inside the cap's cylinder, until one holds [`WIDENING`]
/// times the first 2 mm's mean, or none.
fn tube_length(voxels: &[(usize, [f64; 3])], cap: &Cap) -> f64 {
    let depth = (MAX_TRIM_MM + KEEP_MM) as usize + 2;
    let mut slabs = vec![0usize; depth];
    for &(_, p) in voxels {
        let (t, r) = cap.place(p);
        if t <= 0.0 && r <= cap.zone_radius_mm {
            let k = (-t).floor() as usize;
            if k < depth {
                slabs[k] += 1;
            }
        }
    }
    let end = (slabs[0] + slabs[1]) as f64 / 2.0;
    if end == 0.0 {
        return 0.0;
    }
    let widened = slabs
        .iter()
        .position(|&n| n == 0 || n as f64 > WIDENING * end)
        .unwrap_or(depth);
    widened as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A ball (the chamber) with a straight tube (the vessel) leaving it
    /// upwards (+z, superior: an SVC) and ending inside the grid.
    fn chamber_with_vein() -> LabelMap {
        let n = 64;
        let mut map = LabelMap::isotropic([n; 3], 1.0, [0.0; 3]);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let (x, y, z) = (i as f64 - 32.0, j as f64 - 32.0, k as f64 - 20.0);
                    let ball = x * x + y * y + z * z <= 12.0 * 12.0;
                    let tube = x * x + y * y <= 3.5 * 3.5 && (0.0..=34.0).contains(&z);
                    if ball || tube {
                        let v = map.index(i, j, k);
                        map.data[v] = Structure::RA.label();
                    }
                }
            }
        }
        map
    }

    #[test]
    fn a_trim_shortens_the_tube_and_stops_before_the_chamber() {
        let map = chamber_with_vein();
        let caps = find_caps(&map).caps;
        assert_eq!(caps.len(), 1, "{caps:?}");
        let voxels = structure_voxels(&map, Structure::RA);
        let tube = tube_length(&voxels, &caps[0]);
        // The tube leaves the ball at z = 12 and ends at z = 34 (22 mm);
        // the cap sits a little inside the end.
        assert!((15.0..=23.0).contains(&tube), "tube {tube} mm");
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (trimmed, trims) = trim_vessel_ends(&map, &mut rng);
        assert_eq!(trims.len(), 1);
        let removed = map.count(Structure::RA) - trimmed.count(Structure::RA);
        let t = &trims[0];
        assert!(
            t.trim_mm >= 1.0 && t.trim_mm <= t.tube_mm - KEEP_MM,
            "{t:?}"
        );
        // About the tube's cross-section (pi 3.5^2 = 38 voxels) per mm.
        let per_mm = removed as f64 / t.trim_mm;
        assert!((25.0..80.0).contains(&per_mm), "{removed} voxels for {t:?}");
        // The ball is untouched.
        let ball = map.index(32, 32, 20 + 11);
        assert_eq!(trimmed.data[ball], Structure::RA.label());
    }
}
