//! The type-space contact term of the training loss (not in the reference).
//!
//! Why: the occupancy loss fits each subject through the flow, and the
//! type template that results is the average of a type's subjects after
//! alignment. Where subjects disagree by a few mm (the atrial septum, the
//! aortic root over the septum, a pulmonary atresia's gap) the average is a
//! soft zone in which two blood pools overlap or nearly meet, and the
//! template's label map then shows contacts the type does not have (a
//! Normal template's LA-RA leak, DORV read as ToF, PuA's RV-PA never cut)
//! or loses ones it has (the ASD of ASD+VSD). Those are exactly what
//! `diagnose` reads, so the templates of 7 of 14 training types were
//! diagnosed as another type.
//!
//! What: every training subject's blood-pool contacts are read from its
//! label map (`diagnose`'s report, [`crate::diagnose::analyse`]): a pair is **touching**
//! when it shares at least [`DEFAULT_MIN_CONTACT_MM2`] of voxel faces (the
//! checker's threshold) and **separated** when it shares none. The batch's
//! points, flowed into type space and *detached* (only the type network
//! learns from this term, so the flow cannot dodge it by moving points
//! away), are probed in pairs `x`, `x + delta`, `delta` one of +-x, +-y,
//! +-z of [`CONTACT_PROBE_MM`] by point index (the checker's face
//! neighbours). With `s` the type template's occupancies clamped to [0, 1]
//! and `P_ab = s_a(x) s_b(x + delta)`:
//! - `separated` = mean over probes of the sum of `P_ab` over the
//!   subject's separated pairs (both orders): no two separated pools
//!   within `delta` of each other anywhere the subject has points;
//! - `touching` = mean over the subject's touching pairs of
//!   `(1 - mean of the CONTACT_TOP_K largest P_ab)^2` (both orders
//!   averaged): somewhere the two pools do meet.
//!
//! A contact the diagnosis does not read as part of the type is in
//! neither class ([`labelling_contacts`]): a septum the map leaves
//! unlabelled (clinical label sets paint the atrial septum and the RV wall
//! at the aortic root into the pools) and an artery's contact with a
//! ventricle it does not leave. Otherwise a normal heart in a clinical
//! label style would teach the Normal template an ASD or an override.
//!
//! With `TouchingPairs::Varying` (the small presets' default) the touching
//! mean is only over [`varying_pairs`]: spread over every touching pair, the
//! ASD's LA-RA was a seventh of a small term and the ASD types' templates
//! lost it once the separated weight was high enough to stop the leaks.
//!
//! The probes are every [`CONTACT_PROBE_STRIDE`]-th point, so the term
//! follows the sampling mix (junction and separation voxels are 3/8 of the
//! points) at a sixth of a forward pass more.

use tch::{Kind, Tensor};

use crate::base::anatomy::Structure;
use crate::diagnose::{analyse, SeptalContact, TopologyReport, DEFAULT_MIN_CONTACT_MM2};
use crate::labelmap::LabelMap;
use crate::model::network::Sdf4chd;

/// Distance between the two points of a probe (mm): about one voxel of the
/// 128^3 template grid the checker reads.
pub const CONTACT_PROBE_MM: f64 = 1.5;
/// Every `CONTACT_PROBE_STRIDE`-th training point is a probe.
pub const CONTACT_PROBE_STRIDE: i64 = 2;
/// Probes averaged for a touching pair's best contact.
pub const CONTACT_TOP_K: i64 = 16;

const C: usize = Structure::COUNT;

/// One subject's blood-pool contact classes, channel x channel (symmetric;
/// the myocardium and the diagonal are in neither class).
#[derive(Clone, Debug, PartialEq)]
pub struct ContactMasks {
    pub separated: [[f32; C]; C],
    pub touching: [[f32; C]; C],
}

/// The contact classes of a label map (see the module docs).
pub fn subject_contacts(map: &LabelMap) -> ContactMasks {
    let report = analyse(map, DEFAULT_MIN_CONTACT_MM2);
    let mut m = ContactMasks {
        separated: [[0.0; C]; C],
        touching: [[0.0; C]; C],
    };
    for a in Structure::ALL.into_iter().filter(|s| s.is_blood_pool()) {
        for b in Structure::ALL
            .into_iter()
            .filter(|s| s.is_blood_pool() && *s != a)
        {
            let mm2 = report.contact(a, b);
            let (i, j) = (a.index(), b.index());
            m.separated[i][j] = if mm2 == 0.0 { 1.0 } else { 0.0 };
            m.touching[i][j] = if mm2 >= DEFAULT_MIN_CONTACT_MM2 {
                1.0
            } else {
                0.0
            };
        }
    }
    for (a, b) in labelling_contacts(&report) {
        let (i, j) = (a.index(), b.index());
        for (x, y) in [(i, j), (j, i)] {
            m.separated[x][y] = 0.0;
            m.touching[x][y] = 0.0;
        }
    }
    m
}

/// The pools that touch by the labelling rather than by the anatomy: a
/// septal contact `diagnose` reads as an unresolved or uncertain septum,
/// and a great artery's contact with a ventricle that is not its origin.
pub fn labelling_contacts(r: &TopologyReport) -> Vec<(Structure, Structure)> {
    use Structure::*;
    let septal = [(LV, RV, &r.why.vsd), (LA, RA, &r.why.asd)]
        .into_iter()
        .filter(|(_, _, p)| {
            p.rim
                .is_some_and(|rim| rim.reading != SeptalContact::Opening)
        })
        .map(|(a, b, _)| (a, b));
    let arterial = [(Ao, &r.why.aorta), (PA, &r.why.pulmonary)]
        .into_iter()
        .flat_map(|(artery, w)| {
            [(LV, w.lv), (RV, w.rv)]
                .into_iter()
                .filter(|(v, p)| p.contact_mm2 > 0.0 && !w.from.contains(v))
                .map(move |(v, _)| (artery, v))
        });
    septal.chain(arterial).collect()
}

/// The pairs that touch in some subject and are separated in another: the
/// contacts a diagnosis switches. Contacts every subject has (a chamber and
/// its vessel, an atrium and its ventricle) are left to the occupancy loss,
/// so the touching term's mean is over the defects' pairs and an ASD's
/// LA-RA weighs as much as the pairs every heart has.
pub fn varying_pairs<'a>(masks: impl IntoIterator<Item = &'a ContactMasks>) -> [[f32; C]; C] {
    let (mut ever_sep, mut ever_touch) = ([[false; C]; C], [[false; C]; C]);
    for m in masks {
        for i in 0..C {
            for j in 0..C {
                ever_sep[i][j] |= m.separated[i][j] > 0.0;
                ever_touch[i][j] |= m.touching[i][j] > 0.0;
            }
        }
    }
    let mut out = [[0.0; C]; C];
    for i in 0..C {
        for j in 0..C {
            out[i][j] = if ever_sep[i][j] && ever_touch[i][j] {
                1.0
            } else {
                0.0
            };
        }
    }
    out
}

/// `[B, 7, 7]` tensors (separated, touching) of a batch's subjects.
pub fn mask_tensors(masks: &[&ContactMasks]) -> (Tensor, Tensor) {
    let stack = |f: fn(&ContactMasks) -> &[[f32; C]; C]| {
        let v: Vec<f32> = masks
            .iter()
            .flat_map(|m| f(m).iter().flatten().copied())
            .collect();
        Tensor::from_slice(&v).view([masks.len() as i64, C as i64, C as i64])
    };
    (stack(|m| &m.separated), stack(|m| &m.touching))
}

/// The probe offsets for `k` probes `[k, 3]` (cube units, `h` long): probe
/// `i` is shifted along axis `(i / 2) % 3`, positive for even `i`.
pub fn probe_offsets(k: i64, h: f64) -> Tensor {
    let v: Vec<f32> = (0..k)
        .flat_map(|i| {
            let mut d = [0f32; 3];
            d[((i / 2) % 3) as usize] = if i % 2 == 0 { h as f32 } else { -h as f32 };
            d
        })
        .collect();
    Tensor::from_slice(&v).view([k, 3])
}

/// The two contact terms `(separated, touching)` (0-dim each) for type-space
/// points `p_t` `[B, N, 3]` (the flowed training points after the tanh;
/// detached here), the batch's diagnoses `[B, 6]` and its masks
/// ([`mask_tensors`]); `h` is [`CONTACT_PROBE_MM`] in cube units.
pub fn contact_terms(
    model: &Sdf4chd,
    p_t: &Tensor,
    diagnosis: &Tensor,
    separated: &Tensor,
    touching: &Tensor,
    h: f64,
) -> (Tensor, Tensor) {
    let x = p_t.detach().slice(1, 0, None, CONTACT_PROBE_STRIDE);
    let k = x.size()[1];
    let shifted = &x + probe_offsets(k, h);
    let s = model
        .type_template(&Tensor::cat(&[&x, &shifted], 1), diagnosis)
        .clamp(0.0, 1.0);
    let (here, there) = (s.slice(1, 0, k, 1), s.slice(1, k, 2 * k, 1));
    // P[b, i, a, c] = s_a(x_i) s_c(x_i + delta_i).
    let pairs = here.unsqueeze(3) * there.unsqueeze(2);
    let sep = (&pairs * separated.unsqueeze(1))
        .sum_dim_intlist(&[2i64, 3][..], false, Kind::Float)
        .mean(Kind::Float);
    let top = CONTACT_TOP_K.min(k);
    let best: Tensor = pairs
        .topk(top, 1, true, false)
        .0
        .mean_dim(&[1i64][..], false, Kind::Float);
    let miss = (-best + 1.0).square() * touching;
    let n_touch = touching.sum(Kind::Float).clamp_min(1.0);
    let touch = miss.sum(Kind::Float) / n_touch;
    (sep, touch)
}
