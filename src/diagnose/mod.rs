//! The topology checker behind `chdmesh diagnose`: which structures touch
//! (contact areas in mm^2 of shared voxel faces), the 6-connected components
//! of each structure, and the CHD diagnosis that follows from the contacts.
//!
//! Rules (blood-pool contacts only; a contact *counts* when its area is at
//! least [`DEFAULT_MIN_CONTACT_MM2`] and part of it lies in the bulk of both
//! pools, not in a thin sheet or a bridge of a few voxels: see [`core`]):
//! - VSD: LV touches RV.  ASD: LA touches RA.
//! - A great artery's origin is the ventricle, or the two ventricles, that
//!   hold a substantial share ([`MIN_ORIGIN_SHARE`]) of its contact with the
//!   ventricles: a few mm^2 of spurious contact beside a valve of hundreds
//!   does not make an artery override the septum.
//! - The great arteries are classified by their origins:
//!   Ao on LV only and PA on RV only is the normal relation;
//!   Ao on both ventricles is an overriding aorta, called ToF;
//!   Ao on RV only with PA on LV only is TGA;
//!   Ao on RV only with PA on RV only (or atretic) is DORV;
//!   Ao on RV only with PA on both (a PA overriding the septum, Taussig-Bing) is DORV+TGA;
//!   PA touching no ventricle is PuA.
//!   Anything else (an artery on no ventricle, both arteries on the LV) is
//!   reported in `notes` and adds no flag.
//! - A map without one of the seven structures is not a heart: it gets no
//!   diagnosis that [`TopologyReport::is`] accepts. A structure of fewer
//!   than [`MIN_STRUCTURE_VOXELS`] voxels, or one spanning fewer than
//!   [`MIN_STRUCTURE_SPAN_VOXELS`] along an axis (a slab, a slice, stray
//!   voxels), counts as absent, with a note saying so.
//!
//! Every decision, with the contacts and shares it used, is in the report's
//! `why`.

pub mod cohort;
mod core;
pub mod septum;

use serde::Serialize;
use std::collections::BTreeMap;

use crate::base::anatomy::{Defect, Diagnosis, Reading, Structure};
use crate::labelmap::LabelMap;
pub use core::{core_contact_areas, MIN_CONTACT_DEPTH_MM};
pub use septum::{RimWhy, SeptalContact};

/// Smallest contact area (mm^2) that counts as a connection. Segmentation
/// noise between structures stays well below it (the real map's stray
/// Myo-RA contact is 5 voxel faces, about 1.3 mm^2), while a defect of
/// 3.2 mm diameter, about the smallest visible at CT resolution, has 8 mm^2.
pub const DEFAULT_MIN_CONTACT_MM2: f64 = 8.0;

/// Share of an artery's ventricular contact area a ventricle must hold to
/// be its origin. An overriding aorta holds a third or more on each side;
/// spurious contact through noise a few per cent.
pub const MIN_ORIGIN_SHARE: f64 = 0.15;

/// An artery overrides the septum only over the VSD it needs: its contact
/// with the second ventricle must come within this distance (mm) of the
/// LV-RV contact: about the radius of an adult aortic annulus, so that the
/// second ventricle's part of the orifice borders the VSD. Over the 30
/// overriding arteries of the default and the population cohorts (seed 0)
/// it comes within 0.0-11.3 mm (a thin margin on the largest), in the
/// shipped model's generated VSD+ToF subjects 3.5-4.7 mm; a contact with
/// an unlabelled RV wall beside a normal root lies elsewhere along it.
pub const MAX_OVERRIDE_GAP_MM: f64 = 12.0;

/// Number of label values handled (background + 7 structures).
const NL: usize = 8;

/// Area (mm^2) of a voxel face normal to each index axis: |col_b x col_c|.
fn face_areas(map: &LabelMap) -> [f64; 3] {
    let col = |a: usize| map.affine.fixed_view::<3, 1>(0, a).into_owned();
    [
        col(1).cross(&col(2)).norm(),
        col(0).cross(&col(2)).norm(),
        col(0).cross(&col(1)).norm(),
    ]
}

/// Areas (mm^2) of shared voxel faces between every pair of label values;
/// symmetric, diagonal zero. Faces on the volume's border are not counted.
pub fn contact_areas(map: &LabelMap) -> [[f64; NL]; NL] {
    use rayon::prelude::*;
    let [nx, ny, nz] = map.dims;
    let face_area = face_areas(map);
    let strides = [1, nx, nx * ny];
    let counts = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut c = [[[0u64; NL]; NL]; 3];
            for j in 0..ny {
                for i in 0..nx {
                    let idx = map.index(i, j, k);
                    let a = map.data[idx] as usize;
                    let next = [(i + 1 < nx), (j + 1 < ny), (k + 1 < nz)];
                    for ax in 0..3 {
                        if next[ax] {
                            let b = map.data[idx + strides[ax]] as usize;
                            if a != b {
                                c[ax][a.min(b)][a.max(b)] += 1;
                            }
                        }
                    }
                }
            }
            c
        })
        .reduce(
            || [[[0u64; NL]; NL]; 3],
            |mut x, y| {
                for ax in 0..3 {
                    for a in 0..NL {
                        for b in 0..NL {
                            x[ax][a][b] += y[ax][a][b];
                        }
                    }
                }
                x
            },
        );
    let mut area = [[0.0; NL]; NL];
    for a in 0..NL {
        for b in a + 1..NL {
            let s: f64 = (0..3)
                .map(|ax| counts[ax][a][b] as f64 * face_area[ax])
                .sum();
            area[a][b] = s;
            area[b][a] = s;
        }
    }
    area
}

/// 6-connected components of every structure: a component id per voxel
/// (0 for background) and, per id - 1, (label, voxel count).
pub struct Components {
    pub ids: Vec<u32>,
    pub info: Vec<(u8, usize)>,
}

pub fn components(map: &LabelMap) -> Components {
    let [nx, ny, nz] = map.dims;
    let mut ids = vec![0u32; map.len()];
    let mut info = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..map.len() {
        let label = map.data[seed];
        if label == 0 || ids[seed] != 0 {
            continue;
        }
        info.push((label, 0usize));
        let id = info.len() as u32;
        ids[seed] = id;
        stack.push(seed);
        let mut size = 0;
        while let Some(v) = stack.pop() {
            size += 1;
            let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
            let mut visit = |w: usize| {
                if ids[w] == 0 && map.data[w] == label {
                    ids[w] = id;
                    stack.push(w);
                }
            };
            if i > 0 {
                visit(v - 1);
            }
            if i + 1 < nx {
                visit(v + 1);
            }
            if j > 0 {
                visit(v - nx);
            }
            if j + 1 < ny {
                visit(v + nx);
            }
            if k > 0 {
                visit(v - nx * ny);
            }
            if k + 1 < nz {
                visit(v + nx * ny);
            }
        }
        info[id as usize - 1].1 = size;
    }
    Components { ids, info }
}

impl Components {
    /// Component sizes of one label, largest first.
    pub fn sizes(&self, label: u8) -> Vec<usize> {
        let mut s: Vec<usize> = self
            .info
            .iter()
            .filter(|c| c.0 == label)
            .map(|c| c.1)
            .collect();
        s.sort_unstable_by(|a, b| b.cmp(a));
        s
    }
}

/// Sets to background every voxel outside its structure's largest component.
pub fn keep_largest_components(map: &mut LabelMap) {
    let cc = components(map);
    let mut best = [0u32; NL];
    let mut best_size = [0usize; NL];
    for (n, &(label, size)) in cc.info.iter().enumerate() {
        if size > best_size[label as usize] {
            best_size[label as usize] = size;
            best[label as usize] = n as u32 + 1;
        }
    }
    for (v, id) in map.data.iter_mut().zip(&cc.ids) {
        if *id != 0 && best[*v as usize] != *id {
            *v = 0;
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct StructureComponents {
    pub count: usize,
    /// Voxel counts, largest first.
    pub sizes: Vec<usize>,
    pub volume_ml: f64,
}

/// Everything `diagnose` reports.
#[derive(Clone, Debug, Serialize)]
pub struct TopologyReport {
    /// The type the contacts give; [`Self::is`] also requires a heart.
    #[serde(skip)]
    pub diagnosis: Diagnosis,
    /// In JSON as `diagnosis`: the type, or "not a heart (X absent)".
    #[serde(rename = "diagnosis")]
    pub diagnosis_label: String,
    pub diagnosis_vector: [f32; Defect::COUNT],
    pub min_contact_mm2: f64,
    /// Ventricles each great artery touches.
    pub aorta_from: Vec<Structure>,
    pub pulmonary_from: Vec<Structure>,
    pub overriding_aorta: bool,
    /// Defects whose evidence cannot decide (a septal contact neither an
    /// opening nor an unresolved septum): not in `diagnosis`, and
    /// [`Self::is`] is false for every type while any is here.
    pub uncertain: Vec<Defect>,
    /// All seven structures are present; otherwise the map is not a heart
    /// and [`TopologyReport::is`] is false for every type.
    pub heart: bool,
    pub missing: Vec<Structure>,
    pub notes: Vec<String>,
    /// The contacts and shares each decision used.
    pub why: Why,
    /// Contact areas (mm^2) between every two of background and the structures.
    pub contact_mm2: BTreeMap<String, BTreeMap<String, f64>>,
    pub components: BTreeMap<String, StructureComponents>,
}

/// One pair's contact as the rules saw it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PairWhy {
    pub contact_mm2: f64,
    /// Area of the faces in the bulk of both pools.
    pub core_mm2: f64,
    pub counts: bool,
    /// For a septal contact (LV|RV, LA|RA) large enough to count: whether
    /// it is an opening or a septum the map does not resolve.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rim: Option<RimWhy>,
}

/// A great artery's contacts with the ventricles and its origins.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ArteryWhy {
    pub lv: PairWhy,
    pub rv: PairWhy,
    /// Shares of the artery's ventricular contact area.
    pub lv_share: f64,
    pub rv_share: f64,
    pub from: Vec<Structure>,
    /// Both ventricles held a share, but the ventricles do not connect (no
    /// VSD): an artery cannot override a closed septum, so the origin is
    /// the ventricle with the larger share (the other contact is an
    /// unlabelled ventricular wall beside the root).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub override_without_vsd: bool,
    /// For an artery on both ventricles with a VSD: the least distance
    /// (mm) from its contact with the ventricle of the smaller share to the
    /// LV-RV contact ([`MAX_OVERRIDE_GAP_MM`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub override_gap_mm: Option<f64>,
}

/// The thresholds and every decision's inputs.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Why {
    pub min_contact_mm2: f64,
    pub min_contact_depth_mm: f64,
    pub min_origin_share: f64,
    pub vsd: PairWhy,
    pub asd: PairWhy,
    pub aorta: ArteryWhy,
    pub pulmonary: ArteryWhy,
}

impl TopologyReport {
    /// Whether the map is a heart of type `d` (never for a map missing a
    /// structure, whatever its contacts say).
    pub fn is(&self, d: &Diagnosis) -> bool {
        self.heart && self.uncertain.is_empty() && self.diagnosis == *d
    }

    /// The diagnosis as text: the type, or "not a heart (X absent)".
    pub fn diagnosis_text(&self) -> String {
        self.diagnosis_label.clone()
    }

    /// A heart of its type, or not a heart.
    pub fn reading(&self) -> Reading {
        reading_of(self.diagnosis, &self.missing, &self.uncertain)
    }

    /// The contact area (mm^2) between two structures.
    pub fn contact(&self, a: Structure, b: Structure) -> f64 {
        self.contact_mm2[a.name()][b.name()]
    }
}

fn label_name(l: usize) -> String {
    Structure::from_label(l as u8).map_or("background".to_string(), |s| s.name().to_string())
}

/// The fewest voxels a structure needs to count as present.
pub const MIN_STRUCTURE_VOXELS: usize = 8;
/// The fewest voxels a structure must span along every axis to count as
/// present (a one-voxel slab is no chamber or vessel).
pub const MIN_STRUCTURE_SPAN_VOXELS: usize = 2;

/// How many voxels a label has and how far its voxels span per axis.
#[derive(Clone, Copy, Debug)]
struct Extent {
    voxels: usize,
    span: [usize; 3],
}

impl Extent {
    fn degenerate(&self) -> bool {
        self.voxels < MIN_STRUCTURE_VOXELS
            || self.span.iter().any(|&s| s < MIN_STRUCTURE_SPAN_VOXELS)
    }
}

/// Each label's [`Extent`] (`None` for a label with no voxel), in one pass.
fn label_extents(map: &LabelMap) -> [Option<Extent>; NL] {
    let mut lo = [[usize::MAX; 3]; NL];
    let mut hi = [[0usize; 3]; NL];
    let mut count = [0usize; NL];
    let [nx, ny, _] = map.dims;
    for (n, &l) in map.data.iter().enumerate() {
        let l = l as usize;
        if l == 0 || l >= NL {
            continue;
        }
        let ijk = [n % nx, (n / nx) % ny, n / (nx * ny)];
        count[l] += 1;
        for a in 0..3 {
            lo[l][a] = lo[l][a].min(ijk[a]);
            hi[l][a] = hi[l][a].max(ijk[a]);
        }
    }
    std::array::from_fn(|l| {
        (count[l] > 0).then(|| Extent {
            voxels: count[l],
            span: std::array::from_fn(|a| hi[l][a] - lo[l][a] + 1),
        })
    })
}

/// Runs the checker with the given contact threshold.
pub fn analyse(map: &LabelMap, min_contact_mm2: f64) -> TopologyReport {
    let area = contact_areas(map);
    let core = core_contact_areas(map, MIN_CONTACT_DEPTH_MM);
    let cc = components(map);
    let pair = |a: Structure, b: Structure| {
        let (x, y) = (a.label() as usize, b.label() as usize);
        let mut p = PairWhy {
            contact_mm2: area[x][y],
            core_mm2: core[x][y],
            counts: area[x][y] >= min_contact_mm2 && core[x][y] > 0.0,
            rim: None,
        };
        if p.counts && is_septal(a, b) {
            p.rim = septum::rim(map, a, b).map(|mut r| {
                let atrial = matches!(a, Structure::LA | Structure::RA);
                if atrial
                    && r.reading == SeptalContact::Opening
                    && p.contact_mm2 > septum::MAX_ATRIAL_OPENING_MM2
                {
                    r.reading = SeptalContact::Wide;
                }
                r
            });
            p.counts = p.rim.is_none_or(|r| r.reading == SeptalContact::Opening);
        }
        p
    };
    let present = |s: Structure| map.data.contains(&s.label());
    let extents = label_extents(map);
    let missing: Vec<Structure> = Structure::ALL
        .into_iter()
        .filter(|&s| extents[s.label() as usize].is_none_or(|e| e.degenerate()))
        .collect();
    let vsd_points = std::cell::OnceCell::new();
    let Findings {
        diagnosis,
        mut why,
        mut notes,
        uncertain,
    } = diagnose_from_contacts(&pair, &present, &|artery, ventricle| {
        let vsd =
            vsd_points.get_or_init(|| septum::contact_points(map, Structure::LV, Structure::RV));
        septum::least_distance(&septum::contact_points(map, artery, ventricle), vsd)
    });
    notes.extend(Structure::ALL.into_iter().filter_map(|s| {
        let e = extents[s.label() as usize]?;
        e.degenerate().then(|| {
            format!(
                "{}: {} voxels spanning {}x{}x{}, too small to be the structure (at least {MIN_STRUCTURE_VOXELS} \
                 voxels spanning {MIN_STRUCTURE_SPAN_VOXELS} along each axis): counted as absent",
                s.name(),
                e.voxels,
                e.span[0],
                e.span[1],
                e.span[2]
            )
        })
    }));
    why.min_contact_mm2 = min_contact_mm2;
    let diagnosis_label = reading_of(diagnosis, &missing, &uncertain).to_string();
    TopologyReport {
        diagnosis,
        diagnosis_label,
        diagnosis_vector: diagnosis.vector(),
        min_contact_mm2,
        overriding_aorta: why.aorta.from.len() == 2,
        uncertain,
        aorta_from: why.aorta.from.clone(),
        pulmonary_from: why.pulmonary.from.clone(),
        heart: missing.is_empty(),
        missing,
        notes,
        why,
        contact_mm2: contact_table(&area),
        components: structure_components(&cc, map.voxel_volume() / 1000.0),
    }
}

/// The contact areas by name, every label against every other.
fn contact_table(area: &[[f64; NL]; NL]) -> BTreeMap<String, BTreeMap<String, f64>> {
    area.iter()
        .enumerate()
        .map(|(a, areas)| {
            let row = (0..NL)
                .filter(|&b| b != a)
                .map(|b| (label_name(b), areas[b]))
                .collect();
            (label_name(a), row)
        })
        .collect()
}

/// Each structure's components and volume.
fn structure_components(cc: &Components, voxel_ml: f64) -> BTreeMap<String, StructureComponents> {
    Structure::ALL
        .iter()
        .map(|s| {
            let sizes = cc.sizes(s.label());
            let total: usize = sizes.iter().sum();
            (
                s.name().to_string(),
                StructureComponents {
                    count: sizes.len(),
                    sizes,
                    volume_ml: total as f64 * voxel_ml,
                },
            )
        })
        .collect()
}

/// What the contact rules conclude.
struct Findings {
    diagnosis: Diagnosis,
    why: Why,
    notes: Vec<String>,
    uncertain: Vec<Defect>,
}

/// The pools a septum parts: their contact is a defect only through an
/// opening ([`septum`]).
fn is_septal(a: Structure, b: Structure) -> bool {
    use Structure::*;
    matches!((a, b), (LV, RV) | (RV, LV) | (LA, RA) | (RA, LA))
}

/// A heart of type `diagnosis` when nothing is missing and nothing is left
/// undecided, else uncertain or not a heart.
fn reading_of(diagnosis: Diagnosis, missing: &[Structure], uncertain: &[Defect]) -> Reading {
    if !missing.is_empty() {
        Reading::NotAHeart(missing.to_vec())
    } else if !uncertain.is_empty() {
        Reading::Uncertain(diagnosis, uncertain.to_vec())
    } else {
        Reading::Heart(diagnosis)
    }
}

/// `diagnose` at its default threshold, as a [`Reading`].
pub fn read_heart(map: &LabelMap) -> Reading {
    analyse(map, DEFAULT_MIN_CONTACT_MM2).reading()
}

/// An artery's origins: the ventricles whose contact counts and holds at
/// least [`MIN_ORIGIN_SHARE`] of its ventricular contact area.
fn artery_origins(artery: Structure, pair: &dyn Fn(Structure, Structure) -> PairWhy) -> ArteryWhy {
    let (lv, rv) = (pair(artery, Structure::LV), pair(artery, Structure::RV));
    let total = lv.contact_mm2 + rv.contact_mm2;
    let share = |p: &PairWhy| {
        if total > 0.0 {
            p.contact_mm2 / total
        } else {
            0.0
        }
    };
    let (lv_share, rv_share) = (share(&lv), share(&rv));
    let from = [(Structure::LV, lv, lv_share), (Structure::RV, rv, rv_share)]
        .into_iter()
        .filter(|(_, p, sh)| p.counts && *sh >= MIN_ORIGIN_SHARE)
        .map(|(v, _, _)| v)
        .collect();
    ArteryWhy {
        lv,
        rv,
        lv_share,
        rv_share,
        from,
        override_without_vsd: false,
        override_gap_mm: None,
    }
}

/// With a VSD, an artery on both ventricles overrides only when its
/// contact with the ventricle of the smaller share lies by the VSD
/// (`gap(artery, ventricle)`: the least distance to the LV-RV contact);
/// otherwise its origin is the ventricle of the larger share.
fn override_over_the_vsd(
    artery: Structure,
    a: &mut ArteryWhy,
    gap: &dyn Fn(Structure, Structure) -> Option<f64>,
) {
    if a.from.len() != 2 {
        return;
    }
    let (larger, smaller) = if a.lv_share >= a.rv_share {
        (Structure::LV, Structure::RV)
    } else {
        (Structure::RV, Structure::LV)
    };
    a.override_gap_mm = gap(artery, smaller);
    if a.override_gap_mm.is_none_or(|g| g > MAX_OVERRIDE_GAP_MM) {
        a.from = vec![larger];
    }
}

/// With the ventricles closed to each other (no VSD) no artery overrides
/// the septum, and each ventricle needs an outlet of its own: an artery on
/// both keeps the ventricle the other artery does not leave (its larger
/// share when that does not decide).
fn no_override_without_vsd(aorta: &mut ArteryWhy, pulmonary: &mut ArteryWhy) {
    let single = |a: &ArteryWhy| (a.from.len() == 1).then(|| a.from[0]);
    let other = |v: Structure| {
        if v == Structure::LV {
            Structure::RV
        } else {
            Structure::LV
        }
    };
    let (ao_single, pa_single) = (single(aorta), single(pulmonary));
    for (a, partner) in [(&mut *aorta, pa_single), (&mut *pulmonary, ao_single)] {
        if a.from.len() == 2 {
            let larger = if a.lv_share >= a.rv_share {
                Structure::LV
            } else {
                Structure::RV
            };
            a.from = vec![partner.map_or(larger, other)];
            a.override_without_vsd = true;
        }
    }
}

/// The notes on septal rims and on overrides the rules undid; the septal
/// defects left uncertain.
fn septal_and_override_notes(why: &Why, notes: &mut Vec<String>) -> Vec<Defect> {
    let mut uncertain = Vec::new();
    for (defect, p, name) in [
        (Defect::VSD, &why.vsd, "LV-RV"),
        (Defect::ASD, &why.asd, "LA-RA"),
    ] {
        let Some(rim) = p.rim else { continue };
        match rim.reading {
            SeptalContact::Opening => {}
            SeptalContact::Unresolved => notes.push(format!(
                "the {name} contact ({:.1} mm^2) lies in a septum the map keeps one voxel thick around it \
                 (thin share {:.2} of {} rim voxels): an unlabelled septum, no {defect}",
                p.contact_mm2, rim.thin_share, rim.rim_voxels
            )),
            SeptalContact::Wide => {
                uncertain.push(defect);
                notes.push(format!(
                    "the {name} contact ({:.1} mm^2) is wider than any opening the septum rule reads ({} mm^2): \
                     a large {defect}, or a septum left out of the labels altogether; {defect} uncertain",
                    p.contact_mm2,
                    septum::MAX_ATRIAL_OPENING_MM2
                ));
            }
            SeptalContact::Uncertain => {
                uncertain.push(defect);
                notes.push(format!(
                    "the {name} contact ({:.1} mm^2) is neither an opening with a rim nor an unresolved \
                     septum (thin share {:.2} of {} rim voxels): {defect} uncertain",
                    p.contact_mm2, rim.thin_share, rim.rim_voxels
                ));
            }
        }
    }
    for (artery, a) in [("aorta", &why.aorta), ("pulmonary artery", &why.pulmonary)] {
        if let (Some(g), [v]) = (a.override_gap_mm, a.from.as_slice()) {
            notes.push(format!(
                "the {artery} touches both ventricles, but its contact with the other lies {g:.1} mm from the VSD \
                 (an override sits over it, within {MAX_OVERRIDE_GAP_MM} mm): its origin is the {}",
                v.name()
            ));
        }
        if a.override_without_vsd {
            notes.push(format!(
                "the {artery} touches both ventricles (LV {:.1} mm^2, RV {:.1} mm^2) but they do not connect: \
                 no override without a VSD, its origin is the {}",
                a.lv.contact_mm2,
                a.rv.contact_mm2,
                a.from[0].name()
            ));
        }
    }
    uncertain
}

/// The diagnosis rules of the module header, on the pairs' contacts.
fn diagnose_from_contacts(
    pair: &dyn Fn(Structure, Structure) -> PairWhy,
    present: &dyn Fn(Structure) -> bool,
    override_gap: &dyn Fn(Structure, Structure) -> Option<f64>,
) -> Findings {
    use Structure::*;
    let mut defects = Vec::new();
    let mut notes = Vec::new();
    for s in Structure::ALL {
        if !present(s) {
            notes.push(format!("{} ({}) is absent", s.name(), s.long_name()));
        }
    }
    let mut why = Why {
        min_contact_depth_mm: MIN_CONTACT_DEPTH_MM,
        min_origin_share: MIN_ORIGIN_SHARE,
        vsd: pair(LV, RV),
        asd: pair(LA, RA),
        aorta: artery_origins(Ao, pair),
        pulmonary: artery_origins(PA, pair),
        ..Why::default()
    };
    if !why.vsd.counts {
        no_override_without_vsd(&mut why.aorta, &mut why.pulmonary);
    } else {
        override_over_the_vsd(Ao, &mut why.aorta, override_gap);
        override_over_the_vsd(PA, &mut why.pulmonary, override_gap);
    }
    let uncertain = septal_and_override_notes(&why, &mut notes);
    if why.vsd.counts {
        defects.push(Defect::VSD);
    }
    if why.asd.counts {
        defects.push(Defect::ASD);
    }
    let (ao, pa) = (&why.aorta.from, &why.pulmonary.from);
    let (ao_lv, ao_rv) = (ao.contains(&LV), ao.contains(&RV));
    let (pa_lv, pa_rv) = (pa.contains(&LV), pa.contains(&RV));
    if present(PA) && pa.is_empty() {
        defects.push(Defect::PuA);
    }
    match (ao_lv, ao_rv) {
        (true, true) => defects.push(Defect::ToF),
        (false, true) => match (pa_lv, pa_rv) {
            (true, false) => defects.push(Defect::TGA),
            (true, true) => defects.extend([Defect::DORV, Defect::TGA]),
            (false, _) => defects.push(Defect::DORV),
        },
        (true, false) => {
            if pa_lv {
                notes.push("the pulmonary artery touches the LV while the aorta leaves the LV (unclassified outlet)".into());
            }
        }
        (false, false) => {
            if present(Ao) {
                notes.push("the aorta touches no ventricle (unclassified)".into());
            }
        }
    }
    Findings {
        diagnosis: Diagnosis::from_defects(&defects),
        why,
        notes,
        uncertain,
    }
}

/// A short human summary of a report.
pub fn summary(r: &TopologyReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "diagnosis: {}", r.diagnosis_text());
    let names = |v: &[Structure]| {
        if v.is_empty() {
            "none".to_string()
        } else {
            v.iter().map(|x| x.name()).collect::<Vec<_>>().join("+")
        }
    };
    let _ = writeln!(
        s,
        "aorta from: {}; pulmonary artery from: {}",
        names(&r.aorta_from),
        names(&r.pulmonary_from)
    );
    let _ = writeln!(
        s,
        "blood-pool contacts (mm^2, >= {} counts):",
        r.min_contact_mm2
    );
    for (i, a) in Structure::ALL.iter().enumerate() {
        for b in &Structure::ALL[i + 1..] {
            let v = r.contact_mm2[a.name()][b.name()];
            if v > 0.0 {
                let _ = writeln!(s, "  {:>3}-{:<3} {:>9.1}", a.name(), b.name(), v);
            }
        }
    }
    let _ = writeln!(s, "components:");
    for st in Structure::ALL {
        let c = &r.components[st.name()];
        let _ = writeln!(
            s,
            "  {:<3} {} component(s), {:.1} mL",
            st.name(),
            c.count,
            c.volume_ml
        );
    }
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules(pairs: &[(Structure, Structure)]) -> String {
        let t = |a: Structure, b: Structure| {
            let on = pairs
                .iter()
                .any(|&(x, y)| (x, y) == (a, b) || (y, x) == (a, b));
            let area = if on { 100.0 } else { 0.0 };
            PairWhy {
                contact_mm2: area,
                core_mm2: area,
                counts: on,
                rim: None,
            }
        };
        diagnose_from_contacts(&t, &|_| true, &|_, _| Some(0.0))
            .diagnosis
            .to_string()
    }

    #[test]
    fn contact_rules_give_every_arrangement() {
        use Structure::*;
        let base = [(LA, LV), (RA, RV)];
        let with = |extra: &[(Structure, Structure)]| [&base[..], extra].concat();
        assert_eq!(rules(&with(&[(Ao, LV), (PA, RV)])), "Normal");
        assert_eq!(
            rules(&with(&[(Ao, LV), (PA, RV), (LV, RV), (LA, RA)])),
            "ASD+VSD"
        );
        assert_eq!(
            rules(&with(&[(Ao, LV), (Ao, RV), (PA, RV), (LV, RV)])),
            "VSD+ToF"
        );
        assert_eq!(rules(&with(&[(Ao, RV), (PA, LV)])), "TGA");
        assert_eq!(rules(&with(&[(Ao, RV), (PA, RV), (LV, RV)])), "VSD+DORV");
        assert_eq!(
            rules(&with(&[(Ao, RV), (PA, RV), (PA, LV), (LV, RV)])),
            "VSD+DORV+TGA"
        );
        assert_eq!(rules(&with(&[(Ao, LV), (LV, RV)])), "VSD+PuA");
    }

    #[test]
    fn an_artery_overrides_only_over_the_vsd() {
        let t = |a: Structure, b: Structure| {
            use Structure::*;
            let area = match (a, b) {
                (Ao, LV) => 300.0,
                (Ao, RV) => 100.0,
                (PA, RV) | (LV, RV) | (LV, LA) | (RV, RA) => 200.0,
                _ => 0.0,
            };
            PairWhy {
                contact_mm2: area,
                core_mm2: area,
                counts: area > 0.0,
                rim: None,
            }
        };
        let near = diagnose_from_contacts(&t, &|_| true, &|_, _| Some(5.0));
        assert_eq!(near.diagnosis.to_string(), "VSD+ToF");
        let far = diagnose_from_contacts(&t, &|_| true, &|_, _| Some(20.0));
        assert_eq!(far.diagnosis.to_string(), "VSD");
        assert_eq!(far.why.aorta.from, vec![Structure::LV]);
        assert_eq!(far.why.aorta.override_gap_mm, Some(20.0));
    }

    #[test]
    fn contacts_count_shared_faces_with_their_area() {
        // Two touching blocks on an anisotropic grid.
        let mut a = nalgebra::Matrix4::identity();
        a[(0, 0)] = 0.5;
        a[(1, 1)] = 2.0;
        a[(2, 2)] = 3.0;
        let mut m = LabelMap::new([4, 3, 2], a);
        for k in 0..2 {
            for j in 0..3 {
                for i in 0..4 {
                    let idx = m.index(i, j, k);
                    m.data[idx] = if i < 2 { 1 } else { 2 };
                }
            }
        }
        let area = contact_areas(&m);
        // 3 x 2 faces normal to x, each 2 mm x 3 mm.
        assert!((area[1][2] - 36.0).abs() < 1e-9);
        assert_eq!(area[2][1], area[1][2]);
        assert_eq!(area[0][1], 0.0);
        let cc = components(&m);
        assert_eq!(cc.sizes(1), vec![12]);
    }
}
