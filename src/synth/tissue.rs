//! Tissue classes of a synthetic image and their contrast-enhanced cardiac
//! CT appearance in Hounsfield units (HU), with the sources of each range.
//!
//! A tissue's mean is drawn once per image, uniformly in its range (patients
//! and contrast timing differ); within the tissue a smooth texture of the
//! stated standard deviation is added before blur and scanner noise.
//!
//! Sources:
//! - [P] M. Prokop, M. Galanski: Spiral and Multislice Computed Tomography of
//!   the Body. Thieme, 2003 (tissue attenuation tables: air, lung in
//!   inspiration -850 to -910, fat -50 to -100, muscle and soft tissue
//!   +40 to +60, bone).
//! - [B] T. M. Buzug: Computed Tomography. Springer, 2008, p. 475 (the same
//!   table; cancellous bone about +300, cortical bone +1000 and more).
//! - [S] S. Abbara et al.: SCCT guidelines for the performance and acquisition
//!   of coronary computed tomographic angiography. J Cardiovasc Comput Tomogr
//!   10 (2016) 435-449 (an intravascular attenuation of at least 250 HU is
//!   the goal; image noise of 20-35 HU is typical).
//! - [C] F. Cademartiri et al.: Intravenous contrast material administration at
//!   helical 16-detector row CT coronary angiography: effect of iodine
//!   concentration on vascular attenuation. Radiology 236 (2005) 661-665
//!   (aortic attenuation of about 300-450 HU).
//! - [M] A. A. Mahabadi et al.: Association of epicardial fat with
//!   cardiovascular risk factors and incident myocardial infarction. J Am
//!   Coll Cardiol 61 (2013) 1388-1395 (epicardial fat quantified in the
//!   -190 to -30 HU window; its mean lies near -90).
//! - [Y] Arterial-phase myocardium of 90-140 HU: the normal-myocardium values
//!   of the CT myocardial-perfusion literature (e.g. V. C. Mehra et al., J
//!   Cardiovasc Comput Tomogr 5 (2011) 357-369).
//! - [K] Vertebral trabecular bone of adults about 150-350 HU (P. J.
//!   Pickhardt et al., Ann Intern Med 158 (2013) 588-595: L1 attenuation,
//!   160 HU the osteoporosis threshold).

use serde::{Deserialize, Serialize};

use crate::base::anatomy::Structure;

/// What a voxel of a synthetic image is made of: one of the seven heart
/// structures of the label map, or a tissue of the body around it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tissue {
    Air,
    Lung,
    /// Mediastinal, pericardial and subcutaneous fat.
    Fat,
    /// The fat layer on the heart's surface and in its grooves.
    EpicardialFat,
    /// Chest-wall muscle and other soft tissue.
    SoftTissue,
    CancellousBone,
    CorticalBone,
    Heart(Structure),
}

/// The body tissues, in code order (codes 0..7).
pub const BODY: [Tissue; 7] = [
    Tissue::Air,
    Tissue::Lung,
    Tissue::Fat,
    Tissue::EpicardialFat,
    Tissue::SoftTissue,
    Tissue::CancellousBone,
    Tissue::CorticalBone,
];

/// Number of tissue codes: the body tissues, then the seven structures.
pub const COUNT: usize = BODY.len() + Structure::COUNT;

impl Tissue {
    /// Dense code: body tissues 0..7, then the structures in
    /// [`Structure::ALL`] order.
    pub fn code(self) -> u8 {
        match self {
            Tissue::Heart(s) => (BODY.len() + s.index()) as u8,
            t => BODY.iter().position(|&b| b == t).expect("a body tissue") as u8,
        }
    }

    pub fn from_code(code: u8) -> Tissue {
        let c = code as usize;
        if c < BODY.len() {
            BODY[c]
        } else {
            Tissue::Heart(Structure::ALL[c - BODY.len()])
        }
    }

    /// The tissue of a voxel of label `label` (0 background, else a structure).
    pub fn of_label(label: u8) -> Option<Tissue> {
        Structure::from_label(label).map(Tissue::Heart)
    }

    pub fn name(self) -> &'static str {
        match self {
            Tissue::Air => "air",
            Tissue::Lung => "lung",
            Tissue::Fat => "fat",
            Tissue::EpicardialFat => "epicardial_fat",
            Tissue::SoftTissue => "soft_tissue",
            Tissue::CancellousBone => "cancellous_bone",
            Tissue::CorticalBone => "cortical_bone",
            Tissue::Heart(s) => s.name(),
        }
    }

    pub fn all() -> [Tissue; COUNT] {
        std::array::from_fn(|c| Tissue::from_code(c as u8))
    }
}

/// Which blood is opacified: the time of the scan after the injection.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContrastPhase {
    /// Both sides enhanced (a split bolus, the usual protocol for CHD, where
    /// the right heart matters as much as the left).
    #[default]
    Biphasic,
    /// Left heart and aorta enhanced; the right heart washed out by a saline
    /// chaser.
    Arterial,
    /// Late: both sides at moderate, nearly equal enhancement.
    Venous,
}

impl ContrastPhase {
    pub const ALL: [ContrastPhase; 3] = [
        ContrastPhase::Biphasic,
        ContrastPhase::Arterial,
        ContrastPhase::Venous,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ContrastPhase::Biphasic => "biphasic",
            ContrastPhase::Arterial => "arterial",
            ContrastPhase::Venous => "venous",
        }
    }
}

impl std::str::FromStr for ContrastPhase {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        ContrastPhase::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                format!("unknown contrast phase '{s}' (expected biphasic, arterial or venous)")
            })
    }
}

impl std::fmt::Display for ContrastPhase {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A tissue's CT appearance: the range its mean is drawn from and the
/// standard deviation of its texture (before scanner noise), in HU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HuRange {
    pub mean: (f64, f64),
    pub texture_sd: f64,
}

const fn hu(lo: f64, hi: f64, texture_sd: f64) -> HuRange {
    HuRange {
        mean: (lo, hi),
        texture_sd,
    }
}

/// The CT appearance of `t` in `phase` (sources in the module docs).
pub fn ct_appearance(t: Tissue, phase: ContrastPhase) -> HuRange {
    use ContrastPhase::*;
    match t {
        Tissue::Air => hu(-1005.0, -995.0, 2.0), // [P] definition of the scale
        Tissue::Lung => hu(-900.0, -820.0, 30.0), // [P] inspiration, vessels as texture
        Tissue::Fat => hu(-110.0, -80.0, 10.0),  // [P], [B]
        Tissue::EpicardialFat => hu(-100.0, -75.0, 10.0), // [M]
        Tissue::SoftTissue => hu(40.0, 60.0, 8.0), // [P]
        Tissue::CancellousBone => hu(180.0, 320.0, 40.0), // [K], [B]
        Tissue::CorticalBone => hu(1000.0, 1400.0, 60.0), // [B]
        Tissue::Heart(Structure::Myo) => hu(90.0, 140.0, 6.0), // [Y]
        Tissue::Heart(s) => {
            let left = matches!(s, Structure::LV | Structure::LA | Structure::Ao);
            match (phase, left) {
                (Venous, _) => hu(150.0, 220.0, 6.0), // [C]: the bolus recirculated
                (_, true) => hu(300.0, 450.0, 6.0),   // [C], [S]
                (Biphasic, false) => hu(260.0, 380.0, 8.0), // [S]: at least 250 HU
                (Arterial, false) => hu(120.0, 220.0, 12.0), // saline-diluted, mixing
            }
        }
    }
}

/// Margin (HU) around a tissue's mean range within which the mean measured
/// over the tissue's interior voxels must lie: the texture's own mean over
/// a finite region and the noise move it a little.
pub const MEASURED_MEAN_MARGIN_HU: f64 = 15.0;

/// The range of the standard deviation measured over a structure's interior
/// with the default noise ([`super::SynthOptions::default`]): texture and
/// scanner noise together, as in [S].
pub const MEASURED_SD_RANGE_HU: (f64, f64) = (10.0, 60.0);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for (c, t) in Tissue::all().iter().enumerate() {
            assert_eq!(t.code() as usize, c);
            assert_eq!(Tissue::from_code(c as u8), *t);
        }
        assert_eq!(Tissue::of_label(0), None);
        assert_eq!(Tissue::of_label(5), Some(Tissue::Heart(Structure::Myo)));
    }

    #[test]
    fn enhanced_blood_is_brighter_than_myocardium() {
        for phase in ContrastPhase::ALL {
            let myo = ct_appearance(Tissue::Heart(Structure::Myo), phase).mean.1;
            // In the arterial phase the saline-washed right heart may not be.
            let enhanced = |s: &Structure| {
                s.is_blood_pool()
                    && (phase != ContrastPhase::Arterial
                        || matches!(s, Structure::LV | Structure::LA | Structure::Ao))
            };
            for s in Structure::ALL.into_iter().filter(enhanced) {
                assert!(
                    ct_appearance(Tissue::Heart(s), phase).mean.0 > myo,
                    "{s} {phase:?}"
                );
            }
        }
    }
}
