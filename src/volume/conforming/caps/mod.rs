//! Vessel caps: each free end of a great artery and each venous inflow is
//! cut by a plane normal to the vessel near its end, and the flat face the
//! cut leaves is a named cap (`Ao_outlet`, `PA_left`, `SVC`, `RSPV`), as
//! SimVascular and HeartDeformNets cap their vessels.
//!
//! 1. **Ends** ([`ends::find_ends`]): on the label map, per structure that
//!    carries vessels (Ao, PA, LA, RA), the tips of the geodesic distance
//!    from the structure's root (the arterial valve, else its deepest
//!    voxel) that persist over `MIN_PERSISTENCE_MM`: branches, not bumps.
//!    Each end gets an axis (from the centroids of its last few
//!    centimetres), a cut plane where its cross-section is still full,
//!    and the checks: nothing of another structure beyond the plane (a
//!    free end) or in it (the plane would cut that structure).
//! 2. **Names** ([`name_ends`]) by anatomy, in the world frame of NIfTI
//!    (RAS: +x the patient's left-to-right, +y anterior, +z superior): the
//!    widest aortic end is `Ao_outlet`, others `Ao_branch_k`; the PA's
//!    leftmost and rightmost ends are `PA_left`, `PA_right` (one end:
//!    `PA_outlet`); an RA end above the RA's centroid (more up than
//!    forward) is the `SVC`, below it the `IVC`, any other the appendage
//!    (not capped); the LA's ends are pulmonary veins unless they point or
//!    lie anteriorly (the appendage); an atrial end as wide as the atrium
//!    is a lobe of it, not a vein;
//!    `LSPV`/`LIPV` on the left (by height; one vein: `LPV`), the same on
//!    the right. Two ends that get the same name are numbered (`SVC`,
//!    `SVC_2`) and the report says so. A PA end within
//!    `ATRETIC_STUMP_MM` of a ventricle is an atretic trunk's blind end
//!    (PuA), not an outlet.
//! 3. **The cut** ([`cut_channels`]): in the mesher's label channels, the
//!    structure's channel is capped by a linear ramp across the plane and
//!    background's raised by it, inside a cylinder around the end. The
//!    trilinear interpolation Mesh_3 reads reproduces a linear ramp
//!    exactly, so the cap is a plane, not a blurred voxel staircase.
//! 4. **Tags** ([`tag_facets`]): the structure's background facets whose
//!    corners all lie on the plane inside the cylinder.
//!
//! A subject generated from a template keeps the template's caps facet for
//! facet (same connectivity), so every subject of a type has the same
//! named caps. The push bends a cap by up to about 2 mm, so each is moved
//! back onto its least-squares plane, its wall following
//! ([`flatten_onto_planes`]; [`CapPlanes::AsPushed`] leaves it), and
//! [`planarity`] reports how flat it is.

mod ends;
mod wall;

use serde::{Deserialize, Serialize};

use crate::base::anatomy::Structure;
use crate::labelmap::LabelMap;
use crate::volume::conforming::ConformingMesh;

pub use ends::{EndSkip, SkippedEnd};
pub use wall::WALL_VESSELS;

/// What a cap is an opening of. The numbering is part of the tags
/// ([`CapId::tag`]), so new vessels go at the end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Vessel {
    AoOutlet,
    AoBranch,
    PaLeft,
    PaRight,
    PaOutlet,
    PaBranch,
    Svc,
    Ivc,
    Lspv,
    Lipv,
    Lpv,
    Rspv,
    Ripv,
    Rpv,
    /// The arterial duct feeding an atretic PA from the aorta (an inflow of
    /// the PA, cut on its wall: [`wall`]).
    Duct,
}

/// Which way blood crosses a cap.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Flow {
    /// Venous return (SVC, IVC, pulmonary veins).
    Inflow,
    /// Arterial outflow (aorta, pulmonary arteries).
    Outflow,
}

impl Vessel {
    pub fn base_name(self) -> &'static str {
        match self {
            Vessel::AoOutlet => "Ao_outlet",
            Vessel::AoBranch => "Ao_branch",
            Vessel::PaLeft => "PA_left",
            Vessel::PaRight => "PA_right",
            Vessel::PaOutlet => "PA_outlet",
            Vessel::PaBranch => "PA_branch",
            Vessel::Svc => "SVC",
            Vessel::Ivc => "IVC",
            Vessel::Lspv => "LSPV",
            Vessel::Lipv => "LIPV",
            Vessel::Lpv => "LPV",
            Vessel::Rspv => "RSPV",
            Vessel::Ripv => "RIPV",
            Vessel::Rpv => "RPV",
            Vessel::Duct => "PDA",
        }
    }

    /// The structure whose end it is.
    pub fn structure(self) -> Structure {
        match self {
            Vessel::AoOutlet | Vessel::AoBranch => Structure::Ao,
            Vessel::PaLeft
            | Vessel::PaRight
            | Vessel::PaOutlet
            | Vessel::PaBranch
            | Vessel::Duct => Structure::PA,
            Vessel::Svc | Vessel::Ivc => Structure::RA,
            _ => Structure::LA,
        }
    }

    pub fn flow(self) -> Flow {
        if self == Vessel::Duct {
            return Flow::Inflow;
        }
        match self.structure() {
            Structure::Ao | Structure::PA => Flow::Outflow,
            _ => Flow::Inflow,
        }
    }

    /// Whether `caps` already open this vessel: a cap of it, or of either
    /// vein of its side (so no cap on the wall is needed).
    fn has_cap(self, caps: &[Cap]) -> bool {
        caps.iter().any(|c| self.found_as().contains(&c.id.vessel))
    }

    fn found_as(self) -> &'static [Vessel] {
        match self {
            Vessel::Lpv => &[Vessel::Lpv, Vessel::Lspv, Vessel::Lipv],
            Vessel::Rpv => &[Vessel::Rpv, Vessel::Rspv, Vessel::Ripv],
            Vessel::Svc => &[Vessel::Svc],
            Vessel::Ivc => &[Vessel::Ivc],
            _ => &[Vessel::Duct],
        }
    }

    /// Branches are numbered from 1 even when alone.
    fn always_numbered(self) -> bool {
        matches!(self, Vessel::AoBranch | Vessel::PaBranch)
    }
}

/// A cap's identity: its vessel and, when several ends share the vessel's
/// name, its number (1 for the first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct CapId {
    pub vessel: Vessel,
    pub index: u8,
}

impl CapId {
    /// `Ao_outlet`, `PA_left`, `SVC_2`, `Ao_branch_1`.
    pub fn name(&self) -> String {
        let base = self.vessel.base_name();
        if self.index > 1 || self.vessel.always_numbered() {
            format!("{base}_{}", self.index)
        } else {
            base.to_string()
        }
    }

    /// The cap's number in every exported file, the same for every mesh:
    /// 100 + 10 x the vessel's position in [`Vessel`] + its index (patch
    /// tags are below 80).
    pub fn tag(&self) -> i32 {
        100 + 10 * self.vessel as i32 + i32::from(self.index)
    }
}

/// One cap: its plane (world mm, the normal pointing out of the structure)
/// and the cylinder around the vessel's axis that holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cap {
    pub id: CapId,
    pub name: String,
    pub origin: [f64; 3],
    pub normal: [f64; 3],
    /// Radius of the vessel's cross-section at the plane (mm).
    pub radius_mm: f64,
    /// Radius of the cylinder in which the cut is made and facets tagged.
    pub zone_radius_mm: f64,
    /// How far the cylinder reaches beyond the plane (the end cut away).
    pub cut_depth_mm: f64,
}

impl Cap {
    pub fn structure(&self) -> Structure {
        self.id.vessel.structure()
    }

    /// Whether the cut removes what is at `p`: beyond the plane, inside the
    /// cylinder.
    fn cuts(&self, p: [f64; 3]) -> bool {
        let (t, r) = self.place(p);
        t > 0.0 && t <= self.cut_depth_mm && r <= self.zone_radius_mm
    }

    /// Signed distance of `p` from the plane (positive: cut away), and its
    /// distance from the axis.
    pub fn place(&self, p: [f64; 3]) -> (f64, f64) {
        axial(p, self.origin, self.normal)
    }
}

/// `(t, r)` of `q` against the plane through `o` with unit normal `n`: its
/// height above the plane and its distance from the axis through `o`.
fn axial(q: [f64; 3], o: [f64; 3], n: [f64; 3]) -> (f64, f64) {
    use crate::base::geom::{dot, norm, sub};
    let d = sub(q, o);
    let t = dot(d, n);
    (t, norm(sub(d, n.map(|x| x * t))))
}

/// What the cap search found on one label map.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CapReport {
    pub caps: Vec<Cap>,
    /// Ends found but not capped, with the reason.
    pub skipped: Vec<SkippedEnd>,
    /// Vessel structures with no cap, and renamed duplicates.
    pub notes: Vec<String>,
    /// Voxel volume (mL) the caps cut away, per label 0..=7.
    pub cut_ml: [f64; 8],
    /// The caps cut on a wall ([`wall`]), not at a free end.
    pub on_wall: Vec<WallCap>,
    /// The vessels of [`WALL_VESSELS`] with no cap, on a map that has
    /// their structure (a segmentation that stops them at the chamber).
    pub missing: Vec<Vessel>,
}

/// Finds and names the vessel ends of `map` (module docs), and cuts the
/// duct of an atretic PA on its wall.
pub fn find_caps(map: &LabelMap) -> CapReport {
    let reading = crate::diagnose::analyse(map, crate::diagnose::DEFAULT_MIN_CONTACT_MM2);
    find_caps_with(map, &reading, &[])
}

/// [`find_caps`] on a map read as `reading`, with caps cut on the wall
/// ([`wall`]) for the vessels of `on_wall` that have no free end.
pub fn find_caps_with(
    map: &LabelMap,
    reading: &crate::diagnose::TopologyReport,
    on_wall: &[Vessel],
) -> CapReport {
    let (ends, skipped) = ends::find_ends(map);
    let (mut caps, mut notes) = name_ends(map, ends);
    let atretic = map.count(Structure::PA) > 0 && reading.why.pulmonary.from.is_empty();
    let mut wall: Vec<Vessel> = on_wall.to_vec();
    if atretic {
        wall.push(Vessel::Duct);
    }
    let mut wall_caps = Vec::new();
    for v in wall {
        if v.has_cap(&caps) {
            notes.push(format!(
                "{}: the map shows the vessel's free end, capped there, so no cap on the wall",
                v.base_name()
            ));
            continue;
        }
        match wall::wall_end(map, v, wall_radius(v, &caps)) {
            Ok(e) => {
                let cap = e.into_cap(CapId {
                    vessel: v,
                    index: 1,
                });
                wall_caps.push(WallCap {
                    name: cap.name.clone(),
                    why: wall_reason(v),
                });
                caps.push(cap);
            }
            Err(reason) => notes.push(format!(
                "{}: no place on the {} wall for its cap ({reason:?}), so no cap",
                v.base_name(),
                v.structure().name()
            )),
        }
    }
    caps.sort_by_key(|c| c.id);
    for s in [Structure::Ao, Structure::PA, Structure::LA, Structure::RA] {
        if map.count(s) > 0 && !caps.iter().any(|c| c.structure() == s) {
            notes.push(format!("{}: no free vessel end found, so no cap", s.name()));
        }
    }
    let mut cut_ml = [0.0; 8];
    for cap in &caps {
        let label = cap.structure().label();
        let cut = (0..map.data.len())
            .filter(|&v| map.data[v] == label && cap.cuts(map.voxel_world(v)))
            .count();
        cut_ml[label as usize] += cut as f64 * map.voxel_volume() / 1000.0;
    }
    let missing = WALL_VESSELS
        .into_iter()
        .filter(|v| map.count(v.structure()) > 0)
        .filter(|v| !v.has_cap(&caps))
        .collect();
    CapReport {
        caps,
        skipped,
        notes,
        cut_ml,
        on_wall: wall_caps,
        missing,
    }
}

/// The radius of `v`'s wall cap when the caps found set it: the duct's
/// from the PA branches it feeds ([`wall::DUCT_TO_BRANCH`]).
fn wall_radius(v: Vessel, caps: &[Cap]) -> Option<f64> {
    (v == Vessel::Duct)
        .then(|| {
            caps.iter()
                .filter(|c| c.structure() == Structure::PA && c.id.vessel.flow() == Flow::Outflow)
                .map(|c| c.radius_mm)
                .reduce(f64::min)
        })
        .flatten()
        .map(|r| wall::DUCT_TO_BRANCH * r)
}

/// Why a cap was cut on the wall.
fn wall_reason(v: Vessel) -> String {
    if v == Vessel::Duct {
        "the PA touches no ventricle (pulmonary atresia): the arterial duct from the aorta, which the anatomy leaves out, is its inflow".into()
    } else {
        format!(
            "asked for: the map shows no free end of the {} where it enters the {}",
            v.base_name(),
            v.structure().name()
        )
    }
}

/// A cap cut on a wall rather than at a vessel's free end, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WallCap {
    pub name: String,
    pub why: String,
}

/// Drops the caps of `mesh` that no facet lies on (their end was on a
/// piece of the structure that the mesher did not keep: a floating island,
/// [`crate::volume::conforming::drop_floating_islands`]), from the mesh and from
/// `report`, each with a note.
pub fn drop_lost_caps(mesh: &mut ConformingMesh, report: &mut CapReport) {
    let tagged: std::collections::BTreeSet<u8> =
        mesh.facet_caps.iter().flatten().copied().collect();
    let lost: Vec<String> = (0..mesh.caps.len())
        .filter(|&k| !tagged.contains(&(k as u8)))
        .map(|k| mesh.caps[k].name.clone())
        .collect();
    if lost.is_empty() {
        return;
    }
    for name in &lost {
        report.notes.push(format!(
            "{name}: its end lies on a piece of the structure that the meshing cut off and dropped, so no cap"
        ));
    }
    report.caps.retain(|c| !lost.contains(&c.name));
    let kept = mesh
        .caps
        .iter()
        .filter(|c| !lost.contains(&c.name))
        .cloned()
        .collect();
    *mesh = std::mem::take(mesh).with_caps(kept);
}

/// Names the ends (module docs) and numbers repeated names.
fn name_ends(map: &LabelMap, ends: Vec<ends::End>) -> (Vec<Cap>, Vec<String>) {
    let mut named: Vec<(Vessel, ends::End)> = Vec::new();
    for s in [Structure::Ao, Structure::PA, Structure::RA, Structure::LA] {
        let mine: Vec<ends::End> = ends.iter().filter(|e| e.structure == s).cloned().collect();
        named.extend(vessels_of(map, s, mine));
    }
    let mut caps: Vec<Cap> = Vec::new();
    let mut notes = Vec::new();
    for (vessel, end) in named {
        let index = 1 + caps.iter().filter(|c| c.id.vessel == vessel).count() as u8;
        let id = CapId { vessel, index };
        if index == 2 && !vessel.always_numbered() {
            notes.push(format!(
                "two or more {} ends would be named {}: numbered {}, {}_2, ...",
                vessel.structure().name(),
                vessel.base_name(),
                vessel.base_name(),
                vessel.base_name()
            ));
        }
        caps.push(end.into_cap(id));
    }
    caps.sort_by_key(|c| c.id);
    (caps, notes)
}

/// The vessel each end of structure `s` is, by the rules of the module
/// docs, widest first where the rank decides.
fn vessels_of(map: &LabelMap, s: Structure, mut ends: Vec<ends::End>) -> Vec<(Vessel, ends::End)> {
    ends.sort_by(|a, b| b.radius_mm.total_cmp(&a.radius_mm));
    let x = |e: &ends::End| e.origin[0];
    match s {
        Structure::Ao => ends
            .into_iter()
            .enumerate()
            .map(|(i, e)| {
                let v = if i == 0 {
                    Vessel::AoOutlet
                } else {
                    Vessel::AoBranch
                };
                (v, e)
            })
            .collect(),
        Structure::PA if ends.len() == 1 => {
            ends.into_iter().map(|e| (Vessel::PaOutlet, e)).collect()
        }
        Structure::PA => {
            let left = (0..ends.len()).min_by(|&a, &b| x(&ends[a]).total_cmp(&x(&ends[b])));
            let right = (0..ends.len()).max_by(|&a, &b| x(&ends[a]).total_cmp(&x(&ends[b])));
            let v = |i| match (Some(i) == left, Some(i) == right) {
                (true, _) => Vessel::PaLeft,
                (_, true) => Vessel::PaRight,
                _ => Vessel::PaBranch,
            };
            ends.into_iter()
                .enumerate()
                .map(|(i, e)| (v(i), e))
                .collect()
        }
        Structure::RA => {
            let centre = ends::centroid(map, Structure::RA);
            let cava = |e: &ends::End| {
                if e.origin[2] > centre[2] {
                    Vessel::Svc
                } else {
                    Vessel::Ivc
                }
            };
            ends.into_iter().map(|e| (cava(&e), e)).collect()
        }
        _ => pulmonary_veins(map, ends),
    }
}

/// The LA's ends as pulmonary veins: by side of the LA's centroid, and by
/// height where a side has two or more.
fn pulmonary_veins(map: &LabelMap, ends: Vec<ends::End>) -> Vec<(Vessel, ends::End)> {
    let centre = ends::centroid(map, Structure::LA);
    let (mut left, mut right): (Vec<ends::End>, Vec<ends::End>) =
        ends.into_iter().partition(|e| e.origin[0] < centre[0]);
    let mut out = Vec::new();
    for (side, one, upper, lower) in [
        (&mut left, Vessel::Lpv, Vessel::Lspv, Vessel::Lipv),
        (&mut right, Vessel::Rpv, Vessel::Rspv, Vessel::Ripv),
    ] {
        side.sort_by(|a, b| b.origin[2].total_cmp(&a.origin[2]));
        let n = side.len();
        for (i, e) in side.drain(..).enumerate() {
            let v = match (n, i) {
                (1, _) => one,
                (_, 0) => upper,
                _ if i == n - 1 => lower,
                _ => one,
            };
            out.push((v, e));
        }
    }
    out
}

/// Lowers each cap's structure beyond the cap's plane and raises background
/// there in
/// the mesher's channels (module docs). `world(v)` is the world position
/// of channel voxel `v`; `labels` the channel order (background first).
pub(crate) fn cut_channels(
    caps: &[Cap],
    channels: &mut [u8],
    labels: &[u8],
    world: impl Fn(usize) -> [f64; 3],
    ramp_mm: f64,
) {
    let k = labels.len();
    for cap in caps {
        let Some(c) = labels.iter().position(|&l| l == cap.structure().label()) else {
            continue;
        };
        for (v, ch) in channels.chunks_exact_mut(k).enumerate() {
            let (t, r) = cap.place(world(v));
            if r > cap.zone_radius_mm || t < -2.0 * ramp_mm || t > cap.cut_depth_mm {
                continue;
            }
            // Background takes only what the structure gives up, so other
            // structures in the cylinder keep their boundaries.
            let ramp = |t: f64| (127.5 + 127.5 * t / ramp_mm).round().clamp(0.0, 255.0) as u8;
            let own = ch[c];
            ch[c] = own.min(ramp(-t));
            ch[0] = ch[0].max(ramp(t).min(own));
        }
    }
}

/// The cap of each facet (index into `caps`): a background facet of the
/// cap's structure whose three corners lie within `tol_mm` of its plane,
/// inside its cylinder.
pub fn tag_facets(mesh: &ConformingMesh, caps: &[Cap], tol_mm: f64) -> Vec<Option<u8>> {
    let v = &mesh.volume.vertices;
    mesh.facets
        .iter()
        .zip(&mesh.patches)
        .map(|(f, p)| {
            if p.outside.is_some() {
                return None;
            }
            caps.iter().position(|cap| {
                cap.structure() == p.inside
                    && f.iter().all(|&i| {
                        let (t, r) = cap.place(v[i as usize]);
                        t.abs() <= tol_mm && r <= cap.zone_radius_mm
                    })
            })
        })
        .map(|c| c.map(|c| c as u8))
        .collect()
}

/// How flat each cap of `mesh` is: the largest distance (mm) of its
/// vertices from their least-squares plane, and its area, in cap order.
pub fn planarity(mesh: &ConformingMesh) -> Vec<CapShape> {
    let v = &mesh.volume.vertices;
    let mut out = Vec::new();
    for (k, cap) in mesh.caps.iter().enumerate() {
        let mut corners = Vec::new();
        let mut area = 0.0;
        for (f, c) in mesh.facets.iter().zip(&mesh.facet_caps) {
            if *c == Some(k as u8) {
                corners.extend(f.iter().map(|&i| v[i as usize]));
                area += crate::base::geom::triangle_area(
                    v[f[0] as usize],
                    v[f[1] as usize],
                    v[f[2] as usize],
                );
            }
        }
        out.push(CapShape {
            name: cap.name.clone(),
            tag: cap.id.tag(),
            facets: corners.len() / 3,
            area_mm2: area,
            max_plane_deviation_mm: plane_deviation(&corners),
        });
    }
    out
}

/// A cap as meshed (or pushed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CapShape {
    pub name: String,
    pub tag: i32,
    pub facets: usize,
    pub area_mm2: f64,
    pub max_plane_deviation_mm: f64,
}

/// Largest distance of `points` from their least-squares plane (0 for
/// fewer than 3 points).
fn plane_deviation(points: &[[f64; 3]]) -> f64 {
    let Some((c, normal)) = least_squares_plane(points) else {
        return 0.0;
    };
    points
        .iter()
        .map(|p| crate::base::geom::dot(crate::base::geom::sub(*p, c), normal).abs())
        .fold(0.0, f64::max)
}

/// The least-squares plane of `points`: their centroid and a unit normal
/// (of either sign); None for fewer than 3 points.
fn least_squares_plane(points: &[[f64; 3]]) -> Option<([f64; 3], [f64; 3])> {
    use nalgebra::{Matrix3, Vector3};
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let c = points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + Vector3::from(*p))
        / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = Vector3::from(*p) - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let normal = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    Some((c.into(), normal.into()))
}

/// The caps of `mesh` fitted again to where its vertices now are. After a
/// push the template's planes no longer lie at the caps (measured on the
/// shipped model's sweep: up to 11 mm off and 20 degrees turned), and
/// `info.json` hands them to solver users. Per cap: the normal of the
/// least-squares plane of its facets' corners, pointing out of the
/// structure as its facets do; the origin, its facets' area-weighted
/// centroid on that plane; the radius, the farthest corner from the origin
/// within the plane; the tagging cylinder scaled with the radius. Which
/// facets are the cap does not change. A cap without facets is kept.
pub fn refit(mesh: &ConformingMesh) -> Vec<Cap> {
    use crate::base::geom::{add, cross, dot, norm, sub};
    let v = &mesh.volume.vertices;
    let mut out = mesh.caps.clone();
    for (k, cap) in out.iter_mut().enumerate() {
        let facets: Vec<[[f64; 3]; 3]> = mesh
            .facets
            .iter()
            .zip(&mesh.facet_caps)
            .filter(|(_, c)| **c == Some(k as u8))
            .map(|(f, _)| f.map(|i| v[i as usize]))
            .collect();
        let corners: Vec<[f64; 3]> = facets.iter().flatten().copied().collect();
        let Some((centre, normal)) = least_squares_plane(&corners) else {
            continue;
        };
        let (mut area_normal, mut moment, mut area) = ([0.0; 3], [0.0; 3], 0.0);
        for [a, b, c] in &facets {
            let n = cross(sub(*b, *a), sub(*c, *a));
            let w = 0.5 * norm(n);
            area_normal = add(area_normal, n);
            moment = add(
                moment,
                std::array::from_fn(|i| w * (a[i] + b[i] + c[i]) / 3.0),
            );
            area += w;
        }
        if area <= 0.0 {
            continue;
        }
        let sign = if dot(area_normal, normal) < 0.0 {
            -1.0
        } else {
            1.0
        };
        let normal = normal.map(|x| sign * x);
        let centroid = moment.map(|x| x / area);
        let lift = dot(sub(centroid, centre), normal);
        let origin = std::array::from_fn(|i| centroid[i] - lift * normal[i]);
        (cap.origin, cap.normal) = (origin, normal);
        let radius = corners.iter().fold(0.0, |r: f64, p| r.max(cap.place(*p).1));
        if cap.radius_mm > 0.0 {
            cap.zone_radius_mm *= radius / cap.radius_mm;
        }
        cap.radius_mm = radius;
    }
    out
}

/// Whether caps are made exact planes after a push ([`flatten_onto_planes`]).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum CapPlanes {
    /// Every vertex of a cap moved onto the cap's least-squares plane.
    #[default]
    Flat,
    /// Caps left where the push put them (up to about 2 mm off a plane).
    AsPushed,
}

/// How far a cap was from its plane, and how far it and its wall moved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CapFlattening {
    pub name: String,
    /// Vertices of the cap's facets, rim included.
    pub vertices: usize,
    /// Largest distance of a cap vertex from the plane before (each moved
    /// by its own distance, along the normal).
    pub deviation_before_mm: f64,
    /// Wall vertices moved with the rim ([`flatten_onto_planes`]).
    pub wall_vertices_moved: usize,
    pub max_wall_move_mm: f64,
    /// Wall vertices put back where the push left them, because their move
    /// squeezed a cell with every corner on the surface (of all caps of the
    /// structure).
    pub wall_vertices_kept: usize,
    /// Cap vertices left [`CAP_LIFT_MM`] inside the plane so that a cell
    /// lying wholly on the cap keeps a volume.
    pub lifted_vertices: usize,
}

/// Shortest distance along the vessel's wall over which the rim's move is
/// blended out (mm); it is at least four times the rim's largest move.
const WALL_BLEND_MM: f64 = 6.0;

/// Moves every vertex of each cap's facets in `positions` (the vertices of
/// `mesh` after a push, same indices) onto the least-squares plane of the
/// cap's corners there, along its normal. The rim ring is not planar after
/// a push (a saddle of up to about 1 mm), so moving it alone would kink
/// the wall; the vessel's wall behind it follows, its move blended out
/// smoothly over [`WALL_BLEND_MM`] or more along the vessel. Every move is
/// along the cap's normal, which runs along the vessel, so the wall slides
/// along itself and the rim stays on it. Wall vertices on any other patch
/// (shared with another structure) stay. Vertex indices are unchanged, so
/// correspondence holds.
pub fn flatten_onto_planes(mesh: &ConformingMesh, positions: &mut [[f64; 3]]) -> Flattened {
    let n = positions.len();
    let mut on_cap = vec![false; n];
    let before = positions.to_vec();
    // Vertices on anything but a vessel's wall against background, by structure.
    let mut wall_of: Vec<Option<Structure>> = vec![None; n];
    let mut not_wall = vec![false; n];
    for ((f, p), c) in mesh.facets.iter().zip(&mesh.patches).zip(facet_caps(mesh)) {
        for &v in f {
            let v = v as usize;
            if p.outside.is_some() || c.is_some() || wall_of[v].is_some_and(|s| s != p.inside) {
                not_wall[v] = true;
            }
            wall_of[v] = Some(p.inside);
        }
    }
    let mut out = Vec::new();
    let mut planes = Vec::new();
    for (k, cap) in mesh.caps.iter().enumerate() {
        let cap_facets: Vec<[u32; 3]> = mesh
            .facets
            .iter()
            .zip(facet_caps(mesh))
            .filter(|(_, c)| *c == Some(k as u8))
            .map(|(f, _)| *f)
            .collect();
        let Some(plane) = CapPlane::of(&cap_facets, positions) else {
            out.push(CapFlattening {
                name: cap.name.clone(),
                vertices: 0,
                deviation_before_mm: 0.0,
                wall_vertices_moved: 0,
                max_wall_move_mm: 0.0,
                wall_vertices_kept: 0,
                lifted_vertices: 0,
            });
            continue;
        };
        let wall: Vec<usize> = (0..n)
            .filter(|&v| !not_wall[v] && wall_of[v] == Some(cap.structure()))
            .collect();
        let (mut record, walls) = plane.flatten(positions, &wall);
        record.name = cap.name.clone();
        plane.vertices.iter().for_each(|&v| on_cap[v] = true);
        out.push(record);
        planes.push((k, plane, walls));
    }
    let on_surface = mesh.on_patches();
    let kept = keep_surface_cells(&mesh.volume.tets, &on_surface, &on_cap, &before, positions);
    for (k, plane, walls) in &planes {
        out[*k].lifted_vertices = lift_flattened_cells(&mesh.volume.tets, plane, positions);
        out[*k].wall_vertices_kept = walls
            .iter()
            .filter(|v| kept.binary_search(v).is_ok())
            .count();
    }
    let moved = (0..n).map(|v| positions[v] != before[v]).collect();
    Flattened {
        caps: out,
        on_cap,
        moved,
        as_pushed: before,
    }
}

/// What [`flatten_onto_planes`] did.
pub struct Flattened {
    /// Per cap, in cap order.
    pub caps: Vec<CapFlattening>,
    /// The caps' vertices (to keep on their planes when the cells this
    /// squeezed are repaired).
    pub on_cap: Vec<bool>,
    /// Every vertex moved: caps and walls.
    pub moved: Vec<bool>,
    /// Every vertex where the push put it, before the flattening.
    pub as_pushed: Vec<[f64; 3]>,
}

/// A cell with every corner on the surface cannot be repaired by moving
/// interior vertices, so a wall move that squeezes one (its smallest
/// dihedral angle below [`SQUEEZED_DEG`] and below half what it was) is
/// undone, for the cell's wall corners; repeated until no such cell is
/// left. Cap vertices stay on their planes. Returns the wall vertices put
/// back.
fn keep_surface_cells(
    tets: &[[u32; 4]],
    on_surface: &[bool],
    on_cap: &[bool],
    before: &[[f64; 3]],
    positions: &mut [[f64; 3]],
) -> Vec<usize> {
    let at = |p: &[[f64; 3]], t: &[u32; 4]| t.map(|i| p[i as usize]);
    let mut kept = Vec::new();
    loop {
        let mut undone = false;
        for t in tets {
            let moved_wall: Vec<usize> = t
                .iter()
                .map(|&v| v as usize)
                .filter(|&v| !on_cap[v] && positions[v] != before[v])
                .collect();
            if moved_wall.is_empty() || !t.iter().all(|&v| on_surface[v as usize]) {
                continue;
            }
            if squeezed(&at(positions, t), &at(before, t)) {
                for v in moved_wall {
                    positions[v] = before[v];
                    kept.push(v);
                }
                undone = true;
            }
        }
        if !undone {
            kept.sort_unstable();
            kept.dedup();
            return kept;
        }
    }
}

/// A cell's smallest dihedral angle (degrees) under which the flattening
/// has squeezed it, when that is also below half what it was.
const SQUEEZED_DEG: f64 = 5.0;

/// Whether a cell at `now` is squeezed from what it was at `was`.
fn squeezed(now: &[[f64; 3]; 4], was: &[[f64; 3]; 4]) -> bool {
    use crate::mesh::quality::min_dihedral_deg;
    let now = min_dihedral_deg(now);
    now < SQUEEZED_DEG && now < 0.5 * min_dihedral_deg(was)
}

/// The corners, off the caps, of the cells squeezed between `before` (as
/// pushed) and `after` (flattened, untangled and relaxed): the vertices a
/// last relaxation may move, off their surface if need be.
pub fn squeezed_corners(
    tets: &[[u32; 4]],
    on_cap: &[bool],
    before: &[[f64; 3]],
    after: &[[f64; 3]],
) -> Vec<bool> {
    let at = |p: &[[f64; 3]], t: &[u32; 4]| t.map(|i| p[i as usize]);
    let mut out = vec![false; after.len()];
    for t in tets
        .iter()
        .filter(|t| squeezed(&at(after, t), &at(before, t)))
    {
        t.iter()
            .filter(|&&v| !on_cap[v as usize])
            .for_each(|&v| out[v as usize] = true);
    }
    out
}

/// How far a cap vertex is lifted into its structure where a cell lies
/// wholly on the cap (mm): half the 0.01 mm a flat cap may deviate.
const CAP_LIFT_MM: f64 = 0.005;

/// A cell whose four corners are all on one cap (a sliver Mesh_3 left on
/// the template's cap) is flat once the cap is: one corner is lifted
/// [`CAP_LIFT_MM`] into the structure, the one with the largest opposite
/// face among those whose lift gives the cell a positive volume (not a
/// corner of a ridge between two of its faces on the cap). Returns the
/// corners lifted.
fn lift_flattened_cells(tets: &[[u32; 4]], plane: &CapPlane, positions: &mut [[f64; 3]]) -> usize {
    use crate::base::geom::{cross, norm, sub};
    let on: std::collections::BTreeSet<u32> = plane.vertices.iter().map(|&v| v as u32).collect();
    let mut lifted = 0;
    for t in tets.iter().filter(|t| t.iter().all(|v| on.contains(v))) {
        let face_area = |skip: usize| {
            let f: Vec<[f64; 3]> = (0..4)
                .filter(|&i| i != skip)
                .map(|i| positions[t[i] as usize])
                .collect();
            norm(cross(sub(f[1], f[0]), sub(f[2], f[0])))
        };
        let mut corners = [0, 1, 2, 3];
        corners.sort_by(|&a, &b| face_area(b).total_cmp(&face_area(a)));
        for corner in corners {
            let v = t[corner] as usize;
            let old = positions[v];
            positions[v] = std::array::from_fn(|a| old[a] - CAP_LIFT_MM * plane.normal[a]);
            if crate::mesh::untangle::signed_volume(t.map(|i| positions[i as usize])) > 0.0 {
                lifted += 1;
                break;
            }
            positions[v] = old;
        }
    }
    lifted
}

/// The cap of every facet, as long as the facets (none when untagged).
fn facet_caps(mesh: &ConformingMesh) -> impl Iterator<Item = Option<u8>> + '_ {
    (0..mesh.facets.len()).map(|i| mesh.facet_caps.get(i).copied().flatten())
}

/// A cap's least-squares plane after a push, with its rim's offsets.
struct CapPlane {
    centre: [f64; 3],
    /// Unit normal, out of the structure (as the cap's facets face).
    normal: [f64; 3],
    /// Two unit vectors spanning the plane.
    basis: [[f64; 3]; 2],
    /// The cap's vertices and which are on its rim (shared with the wall).
    vertices: Vec<usize>,
    /// The rim's signed offsets from the plane by angle about the centre,
    /// sorted by angle.
    rim: Vec<(f64, f64)>,
    /// Farthest cap vertex from the centre, within the plane.
    radius: f64,
}

impl CapPlane {
    fn of(facets: &[[u32; 3]], positions: &[[f64; 3]]) -> Option<CapPlane> {
        use crate::base::geom::{add, cross, dot, normalize, sub};
        use std::collections::BTreeMap;
        let mut edges: BTreeMap<(u32, u32), usize> = BTreeMap::new();
        let mut area_normal = [0.0; 3];
        for f in facets {
            for e in 0..3 {
                let (a, b) = (f[e], f[(e + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
            let [a, b, c] = f.map(|i| positions[i as usize]);
            area_normal = add(area_normal, cross(sub(b, a), sub(c, a)));
        }
        let mut on_rim: BTreeMap<usize, bool> = BTreeMap::new();
        for (&(a, b), &count) in &edges {
            for v in [a, b] {
                *on_rim.entry(v as usize).or_default() |= count == 1;
            }
        }
        let corners: Vec<[f64; 3]> = on_rim.keys().map(|&v| positions[v]).collect();
        let (centre, normal) = least_squares_plane(&corners)?;
        let normal = if dot(normal, area_normal) < 0.0 {
            normal.map(|x| -x)
        } else {
            normal
        };
        let seed = if normal[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        let u = normalize(cross(normal, seed))?;
        let basis = [u, cross(normal, u)];
        let mut plane = CapPlane {
            centre,
            normal,
            basis,
            vertices: on_rim.keys().copied().collect(),
            rim: Vec::new(),
            radius: 0.0,
        };
        for (&v, &rim) in &on_rim {
            let (t, angle, r) = plane.place(positions[v]);
            plane.radius = plane.radius.max(r);
            if rim {
                plane.rim.push((angle, t));
            }
        }
        plane.rim.sort_by(|a, b| a.0.total_cmp(&b.0));
        (!plane.rim.is_empty()).then_some(plane)
    }

    /// Offset from the plane, angle about the centre and distance from the
    /// axis of `p`.
    fn place(&self, p: [f64; 3]) -> (f64, f64, f64) {
        use crate::base::geom::{dot, sub};
        let d = sub(p, self.centre);
        let (x, y) = (dot(d, self.basis[0]), dot(d, self.basis[1]));
        (dot(d, self.normal), y.atan2(x), x.hypot(y))
    }

    /// The rim's offset at `angle`, linear between its vertices (periodic).
    fn rim_offset(&self, angle: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let i = self.rim.partition_point(|&(a, _)| a < angle);
        let (a0, t0) = if i == 0 {
            let (a, t) = self.rim[self.rim.len() - 1];
            (a - tau, t)
        } else {
            self.rim[i - 1]
        };
        let (a1, t1) = if i == self.rim.len() {
            let (a, t) = self.rim[0];
            (a + tau, t)
        } else {
            self.rim[i]
        };
        if a1 - a0 <= 0.0 {
            return t0;
        }
        t0 + (t1 - t0) * (angle - a0) / (a1 - a0)
    }

    /// Moves the cap's vertices onto the plane and the `wall` vertices
    /// behind the rim (within 1.5 radii of the axis, up to the blend's
    /// reach along it) by the rim's offset there, blended out smoothly.
    fn flatten(&self, positions: &mut [[f64; 3]], wall: &[usize]) -> (CapFlattening, Vec<usize>) {
        let largest = self.rim.iter().fold(0.0_f64, |m, r| m.max(r.1.abs()));
        let reach = WALL_BLEND_MM.max(4.0 * largest);
        let mut record = CapFlattening {
            name: String::new(),
            vertices: self.vertices.len(),
            deviation_before_mm: 0.0,
            wall_vertices_moved: 0,
            max_wall_move_mm: 0.0,
            wall_vertices_kept: 0,
            lifted_vertices: 0,
        };
        let mut moves: Vec<(usize, f64)> = Vec::new();
        for &v in &self.vertices {
            let (t, _, _) = self.place(positions[v]);
            record.deviation_before_mm = record.deviation_before_mm.max(t.abs());
            moves.push((v, t));
        }
        for &v in wall {
            let (t, angle, r) = self.place(positions[v]);
            let rim = self.rim_offset(angle);
            let behind = rim - t;
            if r > 1.5 * self.radius || !(0.0..reach).contains(&behind) {
                continue;
            }
            let x = 1.0 - behind / reach;
            let w = x * x * (3.0 - 2.0 * x);
            let t_move = w * rim;
            if t_move != 0.0 {
                record.wall_vertices_moved += 1;
                record.max_wall_move_mm = record.max_wall_move_mm.max(t_move.abs());
                moves.push((v, t_move));
            }
        }
        let walls = moves[self.vertices.len()..].iter().map(|m| m.0).collect();
        for (v, t) in moves {
            let p = &mut positions[v];
            *p = std::array::from_fn(|a| p[a] - t * self.normal[a]);
        }
        (record, walls)
    }
}

/// Flattens each cap's rim onto its plane. Mesh_3 rounds the edge where a
/// cap meets the vessel's wall (it does not protect creases), so only the
/// middle of the cross-section is exactly planar. Here the corners of the
/// structure's background facets that face along the cap's normal (within
/// 37 degrees) and lie at most `reach_mm` inside its plane, in its
/// cylinder, are projected onto the plane one at a time, on no other patch;
/// a move is kept only if every cell around the vertex keeps a positive
/// volume and a smallest dihedral angle of at least `min_deg` (or what it
/// had). Returns the vertices moved; then the caps are tagged again.
pub fn flatten_rims(mesh: &mut ConformingMesh, reach_mm: f64, min_deg: f64) -> usize {
    let n = mesh.volume.vertices.len();
    let mut other_patch = vec![false; n];
    let mut facets_of: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, (f, p)) in mesh.facets.iter().zip(&mesh.patches).enumerate() {
        for &v in f {
            facets_of[v as usize].push(i as u32);
            other_patch[v as usize] |= p.outside.is_some();
        }
    }
    let mut cells_of: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (t, tet) in mesh.volume.tets.iter().enumerate() {
        tet.iter()
            .for_each(|&v| cells_of[v as usize].push(t as u32));
    }
    let mut moved = 0;
    for (k, cap) in mesh.caps.clone().iter().enumerate() {
        for v in rim_vertices(mesh, k, reach_mm, &other_patch) {
            let old = mesh.volume.vertices[v];
            let (t, _) = cap.place(old);
            let before = worst_cell(mesh, &cells_of[v]);
            let normals: Vec<Option<[f64; 3]>> = facets_of[v]
                .iter()
                .map(|&f| facet_normal(mesh, f))
                .collect();
            mesh.volume.vertices[v] = std::array::from_fn(|a| old[a] - t * cap.normal[a]);
            let after = worst_cell(mesh, &cells_of[v]);
            let cells_ok = after.0 > 0.0 && after.1 >= min_deg.min(before.1);
            if cells_ok && surface_unfolded(mesh, cap, &facets_of[v], &normals) {
                moved += 1;
            } else {
                mesh.volume.vertices[v] = old;
            }
        }
    }
    let caps = std::mem::take(&mut mesh.caps);
    *mesh = std::mem::take(mesh).with_caps(caps);
    moved
}

/// Unit normal of facet `f`, None when degenerate.
fn facet_normal(mesh: &ConformingMesh, f: u32) -> Option<[f64; 3]> {
    use crate::base::geom::{cross, normalize, sub};
    let [a, b, c] = mesh.facets[f as usize].map(|i| mesh.volume.vertices[i as usize]);
    normalize(cross(sub(b, a), sub(c, a)))
}

/// Whether a move left the facets around the vertex unfolded: none
/// degenerate or turned by more than 60 degrees, and none lying in the
/// cap's plane facing into the structure (coplanar facets overlapping).
fn surface_unfolded(
    mesh: &ConformingMesh,
    cap: &Cap,
    facets: &[u32],
    before: &[Option<[f64; 3]>],
) -> bool {
    use crate::base::geom::dot;
    facets.iter().zip(before).all(|(&f, old)| {
        let Some(new) = facet_normal(mesh, f) else {
            return false;
        };
        let on_plane = mesh.facets[f as usize]
            .iter()
            .all(|&i| cap.place(mesh.volume.vertices[i as usize]).0.abs() <= 1e-9);
        old.is_some_and(|o| dot(o, new) > 0.5) && (!on_plane || dot(new, cap.normal) > 0.0)
    })
}

/// The vertices [`flatten_rims`] tries for cap `k`, nearest the plane
/// first: corners of the rim, the facets reached from the cap's own facets
/// across edges through facets of its structure's background patch that
/// face along its normal and lie at most `reach_mm` inside its plane, in
/// its cylinder (so no other part of the surface is drawn onto the cap).
fn rim_vertices(
    mesh: &ConformingMesh,
    k: usize,
    reach_mm: f64,
    other_patch: &[bool],
) -> Vec<usize> {
    let cap = &mesh.caps[k];
    let v = &mesh.volume.vertices;
    let rim = |i: usize| {
        let (f, p) = (mesh.facets[i], mesh.patches[i]);
        if p.inside != cap.structure() || p.outside.is_some() {
            return false;
        }
        let near = f.iter().all(|&c| {
            let (t, r) = cap.place(v[c as usize]);
            t >= -reach_mm && t <= 0.01 && r <= cap.zone_radius_mm
        });
        near && facet_normal(mesh, i as u32)
            .is_some_and(|n| crate::base::geom::dot(n, cap.normal) >= 0.8)
    };
    let mut by_edge: std::collections::HashMap<(u32, u32), Vec<usize>> =
        std::collections::HashMap::new();
    for i in (0..mesh.facets.len()).filter(|&i| rim(i)) {
        let f = mesh.facets[i];
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let mut reached: std::collections::BTreeSet<usize> = (0..mesh.facets.len())
        .filter(|&i| mesh.facet_caps.get(i) == Some(&Some(k as u8)))
        .collect();
    let mut queue: Vec<usize> = reached.iter().copied().collect();
    while let Some(i) = queue.pop() {
        let f = mesh.facets[i];
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            for &j in by_edge.get(&(a.min(b), a.max(b))).into_iter().flatten() {
                if reached.insert(j) {
                    queue.push(j);
                }
            }
        }
    }
    let mut out: Vec<(f64, usize)> = reached
        .iter()
        .flat_map(|&i| mesh.facets[i])
        .filter(|&c| !other_patch[c as usize])
        .map(|c| (cap.place(v[c as usize]).0.abs(), c as usize))
        .collect();
    out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut seen = std::collections::BTreeSet::new();
    out.into_iter()
        .filter(|x| seen.insert(x.1))
        .map(|x| x.1)
        .collect()
}

/// Smallest signed volume and smallest dihedral angle of `cells`.
fn worst_cell(mesh: &ConformingMesh, cells: &[u32]) -> (f64, f64) {
    let v = &mesh.volume.vertices;
    cells
        .iter()
        .fold((f64::INFINITY, f64::INFINITY), |(vol, deg), &t| {
            let p = mesh.volume.tets[t as usize].map(|i| v[i as usize]);
            (
                vol.min(crate::mesh::untangle::signed_volume(p)),
                deg.min(crate::mesh::quality::min_dihedral_deg(&p)),
            )
        })
}
