//! The defects, cut into a deformed normal heart where a surgeon or a
//! pathologist would find them: septal openings through the real septa,
//! an aortic root moved over the septal crest, great arteries re-routed
//! from new ventricular origins to their own arches and branches, a
//! pulmonary trunk cut above its valve.
//!
//! Every step works on the subject's own voxels (its valves, septa and
//! roots are found from the contacts), so the same code builds every
//! deformed heart; what each step drew and found is in [`DefectParams`].

use std::collections::BTreeSet;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub use super::arteries::{Refusal, Reroute};
use super::voxels::{self, Opening, V3};
use crate::base::anatomy::{Defect, Diagnosis, Structure};
use crate::labelmap::LabelMap;
use crate::phantom::heart::{outlets, Outlets};
use Structure::*;

/// Where the VSD goes through the septum.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum VsdSite {
    /// Perimembranous, just below the aortic valve (the commonest).
    #[default]
    Subaortic,
    /// Through the trabecular septum, halfway to the apex.
    Muscular,
}

/// A septal opening: drawn radius, and where it was cut.
#[derive(Clone, Debug, Serialize)]
pub struct SeptalOpening {
    pub radius_mm: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub site: Option<VsdSite>,
    /// Centre of the opening (mm, phantom grid).
    pub centre_mm: Option<[f64; 3]>,
}

/// An artery moved so that its root straddles the septal crest.
#[derive(Clone, Debug, Serialize)]
pub struct Override {
    pub artery: Structure,
    /// Share of the valve's diameter moved past the crest's line.
    pub fraction: f64,
    /// How far the root's centre moved (mm).
    pub shift_mm: Option<f64>,
}

/// The defect sizes of one subject; `None` for a defect it does not have.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DefectParams {
    pub vsd: Option<SeptalOpening>,
    pub asd: Option<SeptalOpening>,
    pub overriding: Option<Override>,
    pub reroute: Option<Reroute>,
    /// Pulmonary outflow narrowed by this much per side (mm), ToF.
    pub pulmonary_stenosis_mm: Option<f64>,
    /// RV hypertrophy, ToF: the myocardium grown this far (mm) into the
    /// RV from its septal face (see `thicken_rv_wall`).
    pub rv_wall_mm: Option<f64>,
    /// Length of pulmonary trunk removed above the valve (mm), PuA.
    pub pua_gap_mm: Option<f64>,
}

impl DefectParams {
    /// Draws the sizes of every defect `d` has.
    pub fn draw(d: &Diagnosis, site: VsdSite, rng: &mut ChaCha8Rng) -> DefectParams {
        let mut u = |lo: f64, hi: f64| rng.gen_range(lo..hi);
        let opening = |radius_mm, site| SeptalOpening {
            radius_mm,
            site,
            centre_mm: None,
        };
        let arrangement = outlets(d);
        let mut p = DefectParams {
            vsd: d.has(Defect::VSD).then(|| opening(u(4.0, 7.0), Some(site))),
            asd: d.has(Defect::ASD).then(|| opening(u(4.0, 7.5), None)),
            ..DefectParams::default()
        };
        let override_of = match arrangement {
            Outlets::OverridingAorta => Some(Ao),
            Outlets::DoubleOutletTransposed => Some(PA),
            _ => None,
        };
        p.overriding = override_of.map(|artery| Override {
            artery,
            fraction: u(0.4, 0.6),
            shift_mm: None,
        });
        let (aorta_from, pulmonary_from) = match arrangement {
            Outlets::Transposed | Outlets::DoubleOutletTransposed => (RV, LV),
            Outlets::DoubleOutlet => (RV, RV),
            _ => (LV, RV),
        };
        if aorta_from == RV {
            p.reroute = Some(Reroute {
                aorta_from,
                pulmonary_from,
                root_keep_mm: u(5.0, 8.0),
                root_cut_mm: u(8.0, 14.0),
            });
        }
        if d.has(Defect::ToF) {
            p.pulmonary_stenosis_mm = Some(u(1.5, 3.0));
            p.rv_wall_mm = Some(u(2.5, 4.0));
        }
        if d.has(Defect::PuA) {
            p.pua_gap_mm = Some(u(6.0, 12.0));
        }
        p
    }
}

fn pair(a: Structure, b: Structure) -> (u8, u8) {
    (a.label().min(b.label()), a.label().max(b.label()))
}

/// Contacts of the normal heart: the four valves and the ventricular walls.
pub fn normal_contacts() -> BTreeSet<(u8, u8)> {
    [(LV, Myo), (RV, Myo), (LV, LA), (RV, RA), (LV, Ao), (RV, PA)]
        .into_iter()
        .map(|(a, b)| pair(a, b))
        .collect()
}

/// The contacts a subject of type `d` has by design; every other contact
/// between blood pools is removed when the subject is cleaned.
pub fn designed_contacts(d: &Diagnosis) -> BTreeSet<(u8, u8)> {
    let mut pairs = vec![(LV, Myo), (RV, Myo), (LV, LA), (RV, RA)];
    if d.has(Defect::VSD) {
        pairs.push((LV, RV));
    }
    if d.has(Defect::ASD) {
        pairs.push((LA, RA));
    }
    let (ao, pa): (&[Structure], &[Structure]) = match outlets(d) {
        Outlets::Normal => (&[LV], &[RV]),
        Outlets::OverridingAorta => (&[LV, RV], &[RV]),
        Outlets::Transposed => (&[RV], &[LV]),
        Outlets::DoubleOutlet => (&[RV], &[RV]),
        Outlets::DoubleOutletTransposed => (&[RV], &[LV, RV]),
    };
    pairs.extend(ao.iter().map(|&v| (Ao, v)));
    if !d.has(Defect::PuA) {
        pairs.extend(pa.iter().map(|&v| (PA, v)));
    }
    pairs.into_iter().map(|(a, b)| pair(a, b)).collect()
}

/// Cuts every defect of `p` into `map`, a deformed normal heart.
pub fn operate(map: &mut LabelMap, p: &mut DefectParams) -> Result<(), Refusal> {
    let aortic = voxels::opening(map, LV, Ao).ok_or("no aortic valve")?;
    let pulmonary = voxels::opening(map, RV, PA).ok_or("no pulmonary valve")?;
    if let Some(r) = &p.reroute {
        super::arteries::reroute(map, r, &aortic, &pulmonary)?;
    }
    if let Some(o) = &mut p.overriding {
        let vsd = p
            .vsd
            .as_mut()
            .expect("an overriding artery comes with a VSD");
        override_root(map, o, &aortic, vsd)?;
    } else if let Some(vsd) = &mut p.vsd {
        let target = match vsd.site {
            Some(VsdSite::Muscular) => muscular_target(map, &aortic)?,
            _ => aortic.centre,
        };
        vsd.centre_mm = Some(carve_vsd(map, target, vsd.radius_mm, true)?.into());
    }
    if let Some(s) = p.pulmonary_stenosis_mm {
        narrow_pulmonary_outflow(map, s);
    }
    if let Some(t) = p.rv_wall_mm {
        thicken_rv_wall(map, t);
    }
    if let Some(gap) = p.pua_gap_mm {
        cut_pulmonary_trunk(map, gap);
    }
    if let Some(asd) = &mut p.asd {
        asd.centre_mm = Some(carve_asd(map, asd.radius_mm)?.into());
    }
    Ok(())
}

/// Halfway between the aortic valve and the LV apex (the LV voxel
/// farthest from the mitral valve).
fn muscular_target(map: &LabelMap, aortic: &Opening) -> Result<V3, Refusal> {
    let mitral = voxels::opening(map, LV, LA).ok_or("no mitral valve")?;
    let apex = (0..map.data.len())
        .filter(|&v| map.data[v] == LV.label())
        .map(|v| voxels::centre(map, v))
        .max_by(|a, b| {
            (a - mitral.centre)
                .norm()
                .total_cmp(&(b - mitral.centre).norm())
        })
        .ok_or("no LV")?;
    Ok((aortic.centre + apex) / 2.0)
}

/// The interventricular septum: myocardium within a few mm of the
/// thinnest LV-to-RV crossing, near both ventricles.
fn septum(map: &LabelMap, d_lv: &[f32], d_rv: &[f32]) -> Vec<usize> {
    let myo: Vec<usize> = (0..map.data.len())
        .filter(|&v| map.data[v] == Myo.label() && d_lv[v] <= 15.0 && d_rv[v] <= 15.0)
        .collect();
    let thinnest = myo
        .iter()
        .map(|&v| d_lv[v] + d_rv[v])
        .fold(f32::INFINITY, f32::min);
    myo.into_iter()
        .filter(|&v| d_lv[v] + d_rv[v] <= thinnest + 4.0)
        .collect()
}

/// A VSD of `radius` through the septum voxel nearest `target`, kept clear
/// of the great arteries when `clear_of_arteries`. Returns its centre.
pub fn carve_vsd(
    map: &mut LabelMap,
    target: V3,
    radius: f64,
    clear_of_arteries: bool,
) -> Result<V3, Refusal> {
    let (d_lv, d_rv) = (voxels::signed(map, LV), voxels::signed(map, RV));
    // Distances to the arteries only where the site must keep clear of them.
    let d_art =
        clear_of_arteries.then(|| voxels::distance_to(map, |l| l == Ao.label() || l == PA.label()));
    let clearance = (radius + 3.0) as f32;
    let site = septum(map, &d_lv, &d_rv)
        .into_iter()
        .filter(|&v| d_art.as_ref().is_none_or(|d| d[v] >= clearance))
        .min_by(|&a, &b| {
            let (ca, cb) = (voxels::centre(map, a), voxels::centre(map, b));
            (ca - target).norm().total_cmp(&(cb - target).norm())
        })
        .ok_or("no septum to open")?;
    carve_between(map, site, radius, (LV, &d_lv), (RV, &d_rv))
}

/// Opens a cylinder of `radius` from structure `a` to `b` through voxel
/// `site`, along the direction from `a` to `b` there: its background and
/// myocardium voxels join whichever of the two is nearer. Returns the
/// site's centre.
fn carve_between(
    map: &mut LabelMap,
    site: usize,
    radius: f64,
    (a, d_a): (Structure, &[f32]),
    (b, d_b): (Structure, &[f32]),
) -> Result<V3, Refusal> {
    let p = voxels::centre(map, site);
    let u = (voxels::gradient(map, d_a, site) - voxels::gradient(map, d_b, site))
        .try_normalize(1e-9)
        .ok_or("no direction through the septum")?;
    let h = voxels::spacing(map);
    let from = p - u * (d_a[site] as f64 + 2.0 * h);
    let to = p + u * (d_b[site] as f64 + 2.0 * h);
    let points = voxels::bezier(from, u, to, u, 0.0, h / 2.0);
    let (la, lb) = (a.label(), b.label());
    let before = map.data.clone();
    voxels::paint_tube(map, &points, &|_| radius, u8::MAX, &|l| {
        l == 0 || l == Myo.label()
    });
    for (v, l) in map.data.iter_mut().enumerate() {
        if *l == u8::MAX {
            *l = if d_a[v] <= d_b[v] { la } else { lb };
        }
    }
    if voxels::opening(map, a, b).is_none() {
        map.data = before;
        return Err(format!("the opening {a}-{b} closed nothing"));
    }
    Ok(p)
}

/// An ASD through the middle of the interatrial gap.
fn carve_asd(map: &mut LabelMap, radius: f64) -> Result<V3, Refusal> {
    let (d_la, d_ra) = (voxels::signed(map, LA), voxels::signed(map, RA));
    let gap: Vec<usize> = (0..map.data.len())
        .filter(|&v| {
            let l = map.data[v];
            (l == 0 || l == Myo.label()) && d_la[v] <= 12.0 && d_ra[v] <= 12.0
        })
        .collect();
    let closest = gap
        .iter()
        .map(|&v| d_la[v] + d_ra[v])
        .fold(f32::INFINITY, f32::min);
    let near: Vec<usize> = gap
        .into_iter()
        .filter(|&v| d_la[v] + d_ra[v] <= closest + 2.0)
        .collect();
    if near.is_empty() {
        return Err("the atria are not near each other".into());
    }
    let mid = near.iter().map(|&v| voxels::centre(map, v)).sum::<V3>() / near.len() as f64;
    let site = *near
        .iter()
        .min_by(|&&a, &&b| {
            (voxels::centre(map, a) - mid)
                .norm()
                .total_cmp(&(voxels::centre(map, b) - mid).norm())
        })
        .expect("not empty");
    carve_between(map, site, radius, (LA, &d_la), (RA, &d_ra))
}

/// Moves the root of `o.artery` (now on the LV at `valve`) so that its
/// centre passes the septal crest by `o.fraction` of its diameter, and
/// opens the VSD right below it: the artery then rises from both ventricles.
fn override_root(
    map: &mut LabelMap,
    o: &mut Override,
    valve: &Opening,
    vsd: &mut SeptalOpening,
) -> Result<(), Refusal> {
    let (d_lv, d_rv) = (voxels::signed(map, LV), voxels::signed(map, RV));
    let crest = septum(map, &d_lv, &d_rv)
        .into_iter()
        .min_by(|&a, &b| {
            let (ca, cb) = (voxels::centre(map, a), voxels::centre(map, b));
            (ca - valve.centre)
                .norm()
                .total_cmp(&(cb - valve.centre).norm())
        })
        .ok_or("no septal crest")?;
    let q = voxels::centre(map, crest);
    let n = valve.normal;
    let across = |w: V3| w - n * w.dot(&n);
    let towards_rv =
        across(voxels::gradient(map, &d_lv, crest) - voxels::gradient(map, &d_rv, crest))
            .try_normalize(1e-9)
            .ok_or("no direction across the septum")?;
    let shift =
        across(q - valve.centre) + towards_rv * ((o.fraction - 0.5) * 2.0 * valve.radius_mm);
    warp_root(map, o.artery, valve.centre, shift, valve.radius_mm + 6.0);
    o.shift_mm = Some(shift.norm());
    let target = q - n * vsd.radius_mm;
    vsd.centre_mm = Some(carve_vsd(map, target, vsd.radius_mm, false)?.into());
    Ok(())
}

/// Displaces the voxels of `artery` by `shift`, fading as a Gaussian of
/// width `sigma` mm around `centre`: what the root leaves becomes
/// background, what it covers (background, myocardium, ventricles) joins it.
fn warp_root(map: &mut LabelMap, artery: Structure, centre: V3, shift: V3, sigma: f64) {
    let reach = 3.0 * sigma + shift.norm();
    let label = artery.label();
    let before = map.data.clone();
    let src = LabelMap {
        dims: map.dims,
        data: before.clone(),
        affine: map.affine,
    };
    let may_cover = [0, Myo.label(), LV.label(), RV.label(), label];
    for v in 0..map.data.len() {
        let y = voxels::centre(map, v);
        if (y - centre).norm() > reach {
            continue;
        }
        let d = shift * (-(y - centre).norm_squared() / (2.0 * sigma * sigma)).exp();
        let from = voxels::voxel_at(&src, y - d).map(|w| before[w]);
        let now_artery = from == Some(label);
        if now_artery && may_cover.contains(&before[v]) {
            map.data[v] = label;
        } else if !now_artery && before[v] == label {
            map.data[v] = 0;
        }
    }
}

/// Pulmonary stenosis: the first 15 mm of the pulmonary trunk lose
/// `depth` mm of their wall side (the valve's face with the RV stays).
fn narrow_pulmonary_outflow(map: &mut LabelMap, depth: f64) {
    let seeds = voxels::touching(map, PA, RV);
    let g = voxels::geodesic(map, PA.label(), &seeds);
    let wall = voxels::distance_to(map, |l| l != PA.label() && l != RV.label());
    for v in 0..map.data.len() {
        if map.data[v] == PA.label() && g[v] < 15.0 && (wall[v] as f64) <= depth {
            map.data[v] = 0;
        }
    }
}

/// RV hypertrophy: the myocardium grows into the RV's voxels within
/// `depth` mm of it, nearest first, away from the tricuspid, pulmonary and
/// aortic valves (8 mm) and the VSD (3 mm from the LV). The base's
/// myocardium, like the MM-WHS and ImageCHD labels', is the LV wall and the
/// septum, so the hypertrophy thickens the septum on its RV side. The
/// growth keeps the myocardium's topology (a voxel joins only as a simple
/// point): a thresholded layer, like the free-wall sheet before it, was
/// perforated in most ToF subjects (genus 1-16) and the model learned the
/// holes.
fn thicken_rv_wall(map: &mut LabelMap, depth: f64) {
    let d_myo = voxels::distance_to(map, |l| l == Myo.label());
    let far = |s: Structure, mm: f32| {
        let d = voxels::distance_to(map, |l| l == s.label());
        move |v: usize| d[v] > mm
    };
    let (ra, pa, ao, lv) = (far(RA, 8.0), far(PA, 8.0), far(Ao, 8.0), far(LV, 3.0));
    let mut candidates: Vec<usize> = (0..map.data.len())
        .filter(|&v| map.data[v] == RV.label() && d_myo[v] as f64 <= depth)
        .filter(|&v| ra(v) && pa(v) && ao(v) && lv(v))
        .collect();
    candidates.sort_by(|&a, &b| d_myo[a].total_cmp(&d_myo[b]).then(a.cmp(&b)));
    crate::labelmap::topology::grow_preserving_topology(map, Myo.label(), &candidates);
}

/// Pulmonary atresia: the trunk is removed for `gap` mm above the valve;
/// the rest of the trunk and the branches stay.
fn cut_pulmonary_trunk(map: &mut LabelMap, gap: f64) {
    let seeds = voxels::touching(map, PA, RV);
    let g = voxels::geodesic(map, PA.label(), &seeds);
    for (l, &d) in map.data.iter_mut().zip(&g) {
        if *l == PA.label() && (d as f64) < gap {
            *l = 0;
        }
    }
}
