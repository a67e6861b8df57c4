//! The population's spread of heart size and proportions, for the real
//! style's `Variation::Population`: each structure's volume is the base's
//! times a log-normal factor made of three independent parts,
//!
//! `ln(V / V_base) = g + h_side + e_s`,
//!
//! a whole-heart part `g` (body size and sex), a part `h_side` shared by the
//! left heart (LA, LV, Ao) or by the right (RA, RV, PA), and a structure's
//! own `e_s`. The standard deviations come from published adult reference
//! ranges (CMR, SSFP, blood pool without papillary muscles):
//! - indexed to body surface area, ventricular end-diastolic volumes vary
//!   with a coefficient of variation of 14-18 % (LV 82.3 +- 14.7 mL/m^2 in
//!   men, 77.7 +- 10.8 in women; RV 86.2 +- 14.1 and 75.2 +- 13.8: Alfakih
//!   et al., J Magn Reson Imaging 2003;17:323-9), and indexed atrial
//!   volumes as much or more (Maceira et al., J Cardiovasc Magn Reson
//!   2010;12:65 for the LA, 2013;15:29 for the RA): sqrt(side^2 + own^2) =
//!   0.18 in log volume;
//! - the absolute volumes spread further with body size and sex: men's
//!   ventricles are 15-25 % larger than women's, and volumes grow as
//!   BSA^1.2-1.4 (Kawel-Boehm et al., J Cardiovasc Magn Reson 2020;22:87,
//!   the reference ranges' 2020 update; Buechel et al., J Cardiovasc Magn
//!   Reson 2009;11:19 for children): `g` with SD 0.15.
//!
//! Each part is clamped at 2 SD. The heart's size is a similarity (the
//! scale of `g`); the parts of each structure are local size changes of
//! the deformation ([`LocalScale`]) about its centre, over the radius of a
//! ball of its volume. The myocardium's wall changes by its surface offset
//! (+-1 mm, a wall thickness of 8-12 mm in adults changed by up to 2 mm).

use nalgebra::Matrix3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::deform::LocalScale;
use super::Base;
use crate::base::anatomy::Structure;

/// Share of a local factor's ln(volume) the flow realises in the
/// structure (its Gaussian fades within it, and its neighbours give way):
/// 0.6, from the regression of built on drawn volumes over 40 normal
/// subjects of the shipped base. Local factors are drawn divided by it.
pub const LOCAL_GAIN: f64 = 0.6;
/// SD of the whole-heart part of ln(volume).
pub const GLOBAL_LOG_SD: f64 = 0.15;
/// SD of the left or right heart's shared part.
pub const SIDE_LOG_SD: f64 = 0.10;
/// SD of a structure's own part.
pub const OWN_LOG_SD: f64 = 0.15;
/// Every part is clamped at this many SDs.
pub const CLAMP_SD: f64 = 2.0;
/// The myocardium's surface offset (mm) is drawn from +- this.
pub const MYO_OFFSET_MM: f64 = 1.0;
/// A built structure's volume may lie this many combined SDs from the
/// base's before the draw is rejected (the clamps keep the drawn factors
/// within 2; the flow only approaches them).
pub const MAX_LOG_SDS: f64 = 3.0;

/// The blood pools that grow or shrink, and whether each is left-sided.
const SIZED: [(Structure, bool); 6] = [
    (Structure::LA, true),
    (Structure::LV, true),
    (Structure::Ao, true),
    (Structure::RA, false),
    (Structure::RV, false),
    (Structure::PA, false),
];

fn normal(rng: &mut ChaCha8Rng, sd: f64) -> f64 {
    let z: f64 = rng.sample(StandardNormal);
    z.clamp(-CLAMP_SD, CLAMP_SD) * sd
}

/// The heart's linear size factor (the similarity's scale).
pub fn draw_scale(rng: &mut ChaCha8Rng) -> f64 {
    (normal(rng, GLOBAL_LOG_SD) / 3.0).exp()
}

/// The combined SD of a structure's ln(volume).
pub fn log_sd() -> f64 {
    (GLOBAL_LOG_SD.powi(2) + SIDE_LOG_SD.powi(2) + OWN_LOG_SD.powi(2)).sqrt()
}

/// The local size changes of one subject, placed in the velocity field's
/// frame (`scale` and `rotation` as the subject's similarity).
pub fn draw_local_scales(
    base: &Base,
    scale: f64,
    rotation: &Matrix3<f64>,
    rng: &mut ChaCha8Rng,
) -> Vec<LocalScale> {
    let (left, right) = (normal(rng, SIDE_LOG_SD), normal(rng, SIDE_LOG_SD));
    SIZED
        .iter()
        .map(|&(s, is_left)| {
            let log_volume = if is_left { left } else { right } + normal(rng, OWN_LOG_SD);
            let centre = rotation * (base.centroids[s.index()] - base.centre) * scale;
            LocalScale {
                structure: s.name().to_string(),
                centre_mm: [centre.x, centre.y, centre.z],
                radius_mm: base.radii_mm[s.index()] * scale,
                factor: (log_volume / (3.0 * LOCAL_GAIN)).exp(),
            }
        })
        .collect()
}
