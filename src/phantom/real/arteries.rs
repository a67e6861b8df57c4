//! Re-routing the great arteries (TGA, DORV): each root is cut a few
//! centimetres above its valve, and a new root runs from its new origin
//! along a smooth centreline to the artery's own stump, so the arch, the
//! ascending aorta beyond the cut and the pulmonary branches stay the real
//! ones.

use super::voxels::{self, Opening, V3};
use crate::base::anatomy::Structure::{self, *};
use crate::labelmap::LabelMap;
use serde::Serialize;

/// Why a defect could not be cut into this heart (the subject is redrawn).
pub type Refusal = String;

/// Great arteries cut near their roots and joined to new origins.
#[derive(Clone, Debug, Serialize)]
pub struct Reroute {
    pub aorta_from: Structure,
    pub pulmonary_from: Structure,
    /// Length of each root kept on its valve (mm, geodesic from it; the
    /// sinus), and of the artery removed above it.
    pub root_keep_mm: f64,
    pub root_cut_mm: f64,
}

/// Clearance (mm) kept between the walls of two new roots.
const ROOT_CLEARANCE_MM: f64 = 4.0;
/// Largest move (mm) of a new root's middle control points when two roots
/// are bent apart (their centrelines move about three quarters of it).
const MAX_BEND_MM: f64 = 35.0;

/// An open end of a cut artery: the centre, the direction along the
/// artery (away from its valve) and the radius of its cut face.
struct Face {
    centre: V3,
    direction: V3,
    radius_mm: f64,
}

/// An artery cut in two a few millimetres above its valve.
struct Cut {
    /// The voxels of the root left on the valve (the sinus).
    root: Vec<usize>,
    /// The root's open end (none when no root is kept) and the distal
    /// part's open end.
    root_end: Option<Face>,
    distal_start: Face,
}

/// Cuts `artery` (geodesic distance from its face with `ventricle`): the
/// first `keep` mm stay as its root, the next `gap` mm are removed, the rest
/// (the distal artery, its arch or branches) stays.
fn cut_artery(
    map: &mut LabelMap,
    artery: Structure,
    ventricle: Structure,
    keep: f64,
    gap: f64,
) -> Result<Cut, Refusal> {
    let seeds = voxels::touching(map, artery, ventricle);
    let g = voxels::geodesic(map, artery.label(), &seeds);
    let h = voxels::spacing(map);
    let face = |lo: f64, hi: f64| -> Result<Face, Refusal> {
        let (centre, n) = mean_where(map, &g, lo, hi)
            .ok_or_else(|| format!("{artery} ends before {hi:.0} mm"))?;
        let (before, _) = mean_where(map, &g, lo - 6.0, lo).ok_or("empty root")?;
        let (after, _) = mean_where(map, &g, hi, hi + 6.0).ok_or("empty artery")?;
        Ok(Face {
            centre,
            direction: (after - before)
                .try_normalize(1e-9)
                .ok_or("an artery without direction")?,
            radius_mm: ((n as f64 * h * h / (hi - lo) * h) / std::f64::consts::PI).sqrt(),
        })
    };
    let cut = Cut {
        root: (0..map.data.len())
            .filter(|&v| (g[v] as f64) < keep)
            .collect(),
        root_end: if keep > 0.0 {
            Some(face(keep - 2.0 * h, keep)?)
        } else {
            None
        },
        distal_start: face(keep + gap, keep + gap + 2.0 * h)?,
    };
    for (l, &d) in map.data.iter_mut().zip(&g) {
        if (d as f64) >= keep && (d as f64) < keep + gap {
            *l = 0;
        }
    }
    Ok(cut)
}

/// Mean centre and count of the voxels whose `g` lies in `lo..hi`.
fn mean_where(map: &LabelMap, g: &[f32], lo: f64, hi: f64) -> Option<(V3, usize)> {
    let (mut sum, mut n) = (V3::zeros(), 0usize);
    for (v, &d) in g.iter().enumerate() {
        if (d as f64) >= lo && (d as f64) < hi {
            sum += voxels::centre(map, v);
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64, n))
}

/// A new root: control points of its centreline and its radius at both ends.
struct NewRoot {
    control: [V3; 4],
    radius: (f64, f64),
}

impl NewRoot {
    fn new(origin: V3, leaving: V3, origin_radius: f64, stump: &Face) -> NewRoot {
        let reach = 0.35 * (stump.centre - origin).norm();
        NewRoot {
            control: [
                origin,
                origin + leaving * reach,
                stump.centre - stump.direction * reach,
                stump.centre,
            ],
            radius: (origin_radius, stump.radius_mm),
        }
    }

    /// From one open end to another.
    fn between(from: &Face, to: &Face) -> NewRoot {
        NewRoot::new(from.centre, from.direction, from.radius_mm, to)
    }

    fn points(&self, step: f64) -> Vec<V3> {
        voxels::bezier_through(&self.control, step)
    }

    fn radius_at(&self, t: f64) -> f64 {
        self.radius.0 * (1.0 - t) + self.radius.1 * t
    }

    fn paint(&self, map: &mut LabelMap, artery: Structure) {
        let points = self.points(voxels::spacing(map) / 2.0);
        voxels::paint_tube(map, &points, &|t| self.radius_at(t), artery.label(), &|l| {
            l == 0
        });
    }
}

/// Closest distance (mm) between the walls of two new roots' middle
/// halves. Their ends stay where they are (the two sinuses sit side by
/// side, their walls touching), so only the middles can be bent apart.
fn wall_gap(a: &NewRoot, b: &NewRoot) -> f64 {
    let middle = |r: &NewRoot| {
        let p = r.points(1.0);
        let last = (p.len() - 1) as f64;
        p.into_iter()
            .enumerate()
            .map(|(i, x)| (x, i as f64 / last))
            .filter(|(_, t)| (0.25..=0.75).contains(t))
            .map(|(x, t)| (x, r.radius_at(t)))
            .collect::<Vec<_>>()
    };
    let (pa, pb) = (middle(a), middle(b));
    let mut gap = f64::INFINITY;
    for (p, ra) in &pa {
        for (q, rb) in &pb {
            gap = gap.min((p - q).norm() - ra - rb);
        }
    }
    gap
}

/// Bends the two new roots of a TGA apart until their walls are
/// [`ROOT_CLEARANCE_MM`] apart: the aorta's middle control points move
/// forwards (+y, anterior in the RAS frame) and the pulmonary artery's
/// backwards, as the arteries of a transposition run (aorta in front), by
/// at most [`MAX_BEND_MM`] each. Bending along the closest points'
/// direction instead is unstable where the centrelines cross, and grew
/// loops far outside the heart.
fn separate(aorta: &mut NewRoot, pulmonary: &mut NewRoot) -> Result<(), Refusal> {
    let forward = V3::y();
    let mut bent = 0.0;
    loop {
        let gap = wall_gap(aorta, pulmonary);
        if gap >= ROOT_CLEARANCE_MM {
            return Ok(());
        }
        if bent >= MAX_BEND_MM {
            return Err(format!(
                "the re-routed roots stay {gap:.1} mm apart after bending them {MAX_BEND_MM} mm"
            ));
        }
        let step = ((ROOT_CLEARANCE_MM - gap) / 2.0)
            .max(1.0)
            .min(MAX_BEND_MM - bent);
        for c in 1..3 {
            aorta.control[c] += forward * step;
            pulmonary.control[c] -= forward * step;
        }
        bent += step;
    }
}

/// Re-routes the arteries as `r` says. TGA (and Taussig-Bing) swaps the
/// roots: each artery is cut above its sinus, and each sinus joins the
/// other artery's distal part. DORV removes the aortic root and gives the
/// aorta a new origin on the RV beside the pulmonary valve.
pub fn reroute(
    map: &mut LabelMap,
    r: &Reroute,
    aortic: &Opening,
    pulmonary: &Opening,
) -> Result<(), Refusal> {
    if r.pulmonary_from == LV {
        let ao = cut_artery(map, Ao, LV, r.root_keep_mm, r.root_cut_mm)?;
        let pa = cut_artery(map, PA, RV, r.root_keep_mm, r.root_cut_mm)?;
        ao.root.iter().for_each(|&v| map.data[v] = PA.label());
        pa.root.iter().for_each(|&v| map.data[v] = Ao.label());
        let (Some(ao_end), Some(pa_end)) = (&ao.root_end, &pa.root_end) else {
            return Err("no root kept to re-route".into());
        };
        let mut new_ao = NewRoot::between(pa_end, &ao.distal_start);
        let mut new_pa = NewRoot::between(ao_end, &pa.distal_start);
        separate(&mut new_ao, &mut new_pa)?;
        new_ao.paint(map, Ao);
        new_pa.paint(map, PA);
    } else {
        let ao = cut_artery(map, Ao, LV, 0.0, r.root_keep_mm + r.root_cut_mm)?;
        let (origin, leaving) = rv_origin_beside(map, aortic, pulmonary)?;
        NewRoot::new(origin, leaving, aortic.radius_mm, &ao.distal_start).paint(map, Ao);
    }
    Ok(())
}

/// A point of the RV's free surface as near the old aortic valve as it can
/// be while clear of the pulmonary valve and of the LV; and the outward
/// direction there.
fn rv_origin_beside(
    map: &LabelMap,
    aortic: &Opening,
    pulmonary: &Opening,
) -> Result<(V3, V3), Refusal> {
    let d_rv = voxels::signed(map, RV);
    let d_lv = voxels::distance_to(map, |l| l == LV.label());
    let apart = pulmonary.radius_mm + aortic.radius_mm + ROOT_CLEARANCE_MM;
    let site = (0..map.data.len())
        .filter(|&v| {
            map.data[v] == RV.label()
                && voxels::face_neighbours(map, v).any(|w| map.data[w] == 0)
                && (voxels::centre(map, v) - pulmonary.centre).norm() >= apart
                && d_lv[v] as f64 >= aortic.radius_mm + 6.0
        })
        .min_by(|&a, &b| {
            let (ca, cb) = (voxels::centre(map, a), voxels::centre(map, b));
            (ca - aortic.centre)
                .norm()
                .total_cmp(&(cb - aortic.centre).norm())
        })
        .ok_or("no room on the RV for a second outlet")?;
    let out = voxels::gradient(map, &d_rv, site)
        .try_normalize(1e-9)
        .ok_or("no outward direction on the RV")?;
    Ok((voxels::centre(map, site), out))
}
