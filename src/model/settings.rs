//! Training settings: the hyper-parameters stored with a model (so that a
//! resumed run can check it continues the same run), their per-preset
//! defaults, the loss weights and the schedule (phases, learning rate).
//! What each one does is in the training module's documentation.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::base::error::{Error, Result};
use crate::model::config::{Architecture, NetworkConfig};

/// Loss weights (the reference's; the Lipschitz one is the default of
/// [`TrainSettings::lipschitz_weight`]).
pub const W_OCC: f64 = 2.0;
pub const W_CODE: f64 = 0.01;
pub const W_LIP: f64 = 1e-8;
/// Default weights of the contact terms ([`crate::model::contacts`]) for
/// the small presets: separated pools, touching pools (over the varying
/// pairs only, [`TouchingPairs::Varying`]). The separated term is a mean
/// over all probes of what only a few leaking probes contribute (about
/// 2e-4 once trained), so its weight is large: measured on the default
/// cohort with the touching term over all pairs at 0.02, a separated
/// weight of 2 left a spurious ASD (LA-RA leak) in the templates of the
/// types without one (10 of 14 templates right), 20 removed the leaks but
/// also the ASD of most ASD types (8 of 14). Restricting the touching term
/// to the varying pairs and raising it gave the ASD back (fine-tuning the
/// 20 model 600 steps at 0.2: all 7 ASD templates right, no leak); 0.1
/// puts it at about the occupancy terms' size. The paper presets keep the
/// reference's loss (0, 0).
pub const W_SEPARATED_SMALL: f64 = 20.0;
pub const W_TOUCHING_SMALL: f64 = 0.1;
/// Final learning rate as a fraction of the base.
pub const LR_FLOOR: f64 = 0.1;
/// The reference's `pad_num`: rare types are oversampled to this many
/// entries of the list batches are drawn from.
pub const PAD_PER_TYPE: usize = 10;
/// Standard deviation of the initial latent codes.
pub const CODE_INIT_STD: f64 = 0.01;

/// Training hyper-parameters, stored so that a resumed run can check it
/// continues the same run (the run's paths and switches are `train::TrainOptions`).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct TrainSettings {
    pub steps: usize,
    pub batch: usize,
    pub points: usize,
    pub lr: f64,
    pub pretrain_steps: usize,
    pub alter_period: usize,
    pub joint_after: usize,
    pub seed: u64,
    /// Every CHD type (and Normal) appears at least this many times in the
    /// list batches are drawn from (the reference's `pad_num`); 1 = no padding.
    #[serde(default = "no_padding")]
    pub pad_per_type: usize,
    /// Weight of the type decoder's Lipschitz-bound term (the reference's 1e-8).
    #[serde(default = "reference_lipschitz_weight")]
    pub lipschitz_weight: f64,
    /// Weights of the type-space contact terms (separated pools, touching
    /// pools; see `model::contacts`). Models written before they existed
    /// trained without them (0).
    #[serde(default)]
    pub separated_weight: f64,
    #[serde(default)]
    pub touching_weight: f64,
    /// The pairs the touching term covers. Models written before the
    /// choice existed covered all (`all`).
    #[serde(default)]
    pub touching_pairs: TouchingPairs,
    /// Share of each subject's points drawn uniformly over its grid, taken
    /// from the whole-grid quarter (`model::samples::sample_points_mixed`);
    /// 0 (models written before it existed) is the reference's sampling.
    #[serde(default)]
    pub uniform_fraction: f64,
}

impl TrainSettings {
    /// Uniformly drawn points among `n` (see `uniform_fraction`).
    pub fn uniform_points(&self, n: usize) -> usize {
        (self.uniform_fraction * n as f64).round() as usize
    }
}

/// Which of a subject's touching pools the touching term asks to meet in
/// its type template (see `model::contacts`).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TouchingPairs {
    /// Every touching pair.
    #[default]
    All,
    /// Only pairs that are separated in some other training subject: the
    /// contacts a diagnosis switches (LA-RA, LV-RV, the outflow tracts).
    Varying,
}

/// Models written before the weight was a setting used the reference's.
fn reference_lipschitz_weight() -> f64 {
    W_LIP
}

/// Models written before type padding existed drew subjects uniformly.
fn no_padding() -> usize {
    1
}

impl TrainSettings {
    /// Defaults for a network: small (and its variants): 5000 steps, 4096
    /// points, lr 5e-4, the contact terms; paper (and its variants): 36000
    /// steps (2000 epochs of 18 batches), 16384 points, lr 1e-4, the
    /// reference's loss. Both: batch 4, seed 0, 500 pretraining iterations,
    /// alternation period 100 steps, joint training in the second half.
    pub fn defaults_for(network: &NetworkConfig) -> TrainSettings {
        let (steps, points, lr, mut contact) = if network.width == NetworkConfig::paper().width {
            (36_000, 16_384, 1e-4, [0.0, 0.0])
        } else {
            (5000, 4096, 5e-4, [W_SEPARATED_SMALL, W_TOUCHING_SMALL])
        };
        if network.architecture != Architecture::Sdf4chd {
            // The baselines train with the paper's loss: the contact term
            // shapes type templates, which they do not have (NDF's single
            // template cannot follow per-type contacts).
            contact = [0.0, 0.0];
        }
        TrainSettings {
            seed: 0,
            steps,
            batch: 4,
            points,
            lr,
            pretrain_steps: 500,
            alter_period: 100,
            joint_after: steps / 2,
            pad_per_type: PAD_PER_TYPE,
            lipschitz_weight: W_LIP,
            separated_weight: contact[0],
            touching_weight: contact[1],
            touching_pairs: if contact[1] > 0.0 {
                TouchingPairs::Varying
            } else {
                TouchingPairs::All
            },
            uniform_fraction: 0.0,
        }
    }

    /// Refuses settings no run can use.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        if self.steps == 0 || self.batch == 0 || self.points < 4 {
            return bad(format!(
                "steps and batch must be positive and points at least 4 (got {}, {}, {})",
                self.steps, self.batch, self.points
            ));
        }
        self.check_upper_bounds()?;
        if !(self.lipschitz_weight.is_finite() && self.lipschitz_weight >= 0.0) {
            return bad(format!(
                "Lipschitz weight must be non-negative (got {})",
                self.lipschitz_weight
            ));
        }
        for (what, w) in [
            ("separated", self.separated_weight),
            ("touching", self.touching_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return bad(format!(
                    "{what}-contact weight must be non-negative (got {w})"
                ));
            }
        }
        if !(0.0..=0.25).contains(&self.uniform_fraction) {
            return bad(format!(
                "the uniform share of the points must lie in [0, 0.25], the whole-grid quarter it is taken from (got {})",
                self.uniform_fraction
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("learning rate must be positive (got {})", self.lr));
        }
        if self.alter_period == 0 {
            return bad("alter_period must be positive".into());
        }
        Ok(())
    }
}

/// The most optimisation steps (and pretraining iterations) a run may ask
/// for: 10 million, 280 times the paper's schedule.
pub const MAX_STEPS: usize = 10_000_000;
/// The most points one step may sample over its batch (`batch x points`):
/// 2^20, 16 times the paper's, already gigabytes of activations.
pub const MAX_POINTS_PER_STEP: usize = 1 << 20;
/// The most entries a type is padded to.
pub const MAX_PAD_PER_TYPE: usize = 10_000;

impl TrainSettings {
    /// Sizes that would run for ever or allocate without bound.
    fn check_upper_bounds(&self) -> Result<()> {
        if self.steps > MAX_STEPS || self.pretrain_steps > MAX_STEPS {
            return Err(Error::Invalid(format!(
                "steps and pretrain_steps must be at most {MAX_STEPS} (got {} and {})",
                self.steps, self.pretrain_steps
            )));
        }
        if self
            .batch
            .checked_mul(self.points)
            .is_none_or(|n| n > MAX_POINTS_PER_STEP)
        {
            return Err(Error::Invalid(format!(
                "batch x points must be at most {MAX_POINTS_PER_STEP} (got {} x {}): lower `batch` or `points`",
                self.batch, self.points
            )));
        }
        if self.pad_per_type > MAX_PAD_PER_TYPE {
            return Err(Error::Invalid(format!(
                "pad_per_type must be at most {MAX_PAD_PER_TYPE} (got {})",
                self.pad_per_type
            )));
        }
        Ok(())
    }
}

impl TouchingPairs {
    pub fn name(self) -> &'static str {
        match self {
            TouchingPairs::All => "all",
            TouchingPairs::Varying => "varying",
        }
    }
}

impl fmt::Display for TouchingPairs {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TouchingPairs {
    type Err = Error;
    fn from_str(s: &str) -> Result<TouchingPairs> {
        match s {
            "all" => Ok(TouchingPairs::All),
            "varying" => Ok(TouchingPairs::Varying),
            _ => Err(Error::Parse(format!(
                "unknown touching pairs '{s}' (expected all or varying)"
            ))),
        }
    }
}

/// Training phase of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Shape,
    Type,
    Joint,
}

impl Phase {
    pub fn of(step: usize, alter_period: usize, joint_after: usize) -> Phase {
        if step >= joint_after {
            Phase::Joint
        } else if (step / alter_period).is_multiple_of(2) {
            Phase::Shape
        } else {
            Phase::Type
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Phase::Shape => "shape",
            Phase::Type => "type",
            Phase::Joint => "joint",
        }
    }
    /// Which of the groups (type, shape, codes) train.
    pub fn groups(self) -> [bool; 3] {
        match self {
            Phase::Shape => [false, true, true],
            Phase::Type => [true, false, false],
            Phase::Joint => [true, true, true],
        }
    }
}

/// The learning rate of step `step` of `steps` (cosine to `LR_FLOOR lr`).
pub fn learning_rate(lr: f64, step: usize, steps: usize) -> f64 {
    let t = step as f64 / steps.max(1) as f64;
    lr * (LR_FLOOR + (1.0 - LR_FLOOR) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
}
