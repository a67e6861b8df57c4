//! Network sizes of the SDF4CHD model ([`NetworkConfig`]), stored with
//! every checkpoint so that a model can be rebuilt exactly.
//!
//! Two presets:
//! - [`NetworkConfig::paper`]: the reference implementation's configuration
//!   (`config/gen_test_wh.yml`), field for field.
//! - [`NetworkConfig::small`]: the same method (same encodings, same latent
//!   grid 27 x 4 x 4 x 4, same Euler integration) with narrower and shallower
//!   MLPs, sized for training on a 2-core CPU.
//! - `paper-displacement`, `small-displacement`: the paper's Table 4
//!   ablation. The flow is replaced by one displacement predicted by the
//!   same network D from the same inputs: a single Euler step of size 1,
//!   `p' = p + D(p)` (inverse `p - D(p)`), no integration, so nothing keeps
//!   the map invertible. Everything else as the base preset.
//! - `{paper,small}-{ndf,deepsdf,cdeepsdf}`: the paper's baselines
//!   ([`Architecture`]), built from the base preset's parts as its
//!   supplementary material describes, so that sizes, encodings, codes and
//!   training match ours.
//!
//! Layer counts are counts of *hidden* `width -> width` layers: an MLP with
//! `type_mlp_layers = 6` has 1 input layer, 6 hidden layers and 1 output
//! layer (8 linear layers, as the reference's type decoder).

use serde::{Deserialize, Serialize};

use crate::base::anatomy::{Defect, Structure};
use crate::{Error, Result};

/// The names accepted by [`NetworkConfig::from_preset`].
pub const PRESETS: [&str; 10] = [
    "paper",
    "small",
    "paper-displacement",
    "small-displacement",
    "paper-ndf",
    "small-ndf",
    "paper-deepsdf",
    "small-deepsdf",
    "paper-cdeepsdf",
    "small-cdeepsdf",
];

/// Which model the network is: SDF4CHD or one of the paper's baselines.
/// Every architecture has the implicit decoder (the "type decoder" T_dec:
/// same layers, same output activation and occupancy loss); they differ in
/// what feeds it.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Architecture {
    /// SDF4CHD: T_dec(PE6(flow^-1(p)), T_enc(d)) plus the correction C.
    #[default]
    Sdf4chd,
    /// Neural Diffeomorphic Flow: one implicit template T_dec(PE6(p_t))
    /// (no type input) deformed by the same flow; no correction.
    Ndf,
    /// DeepSDF, multi-structure: T_dec(cat[PE6(p), z_s(p)]) with the input
    /// fed again at the middle layer (DeepSDF's latent_in), no Lipschitz
    /// bound, no flow, no type, no correction.
    Deepsdf,
    /// Conditional DeepSDF: DeepSDF with T_enc(d) concatenated to its input.
    Cdeepsdf,
}

impl Architecture {
    pub fn name(self) -> &'static str {
        match self {
            Architecture::Sdf4chd => "sdf4chd",
            Architecture::Ndf => "ndf",
            Architecture::Deepsdf => "deepsdf",
            Architecture::Cdeepsdf => "cdeepsdf",
        }
    }

    /// Points reach the decoder through the flow (and a template exists to
    /// mesh and push): SDF4CHD and NDF.
    pub fn has_flow(self) -> bool {
        matches!(self, Architecture::Sdf4chd | Architecture::Ndf)
    }

    /// The decoder sees the diagnosis through T_enc: SDF4CHD and CDeepSDF.
    pub fn has_type_input(self) -> bool {
        matches!(self, Architecture::Sdf4chd | Architecture::Cdeepsdf)
    }

    /// The correction network C: SDF4CHD only.
    pub fn has_correction(self) -> bool {
        self == Architecture::Sdf4chd
    }

    /// The decoder reads the shape grid at the point itself: the DeepSDFs.
    pub fn decodes_shape(self) -> bool {
        !self.has_flow()
    }
}

/// Sizes and switches of the whole network (type encoder, type decoder,
/// flow and correction). Latent codes are not part of the network; only
/// their shape (`z_s_dim` x `latent_res`^3) is fixed here.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct NetworkConfig {
    /// Name of the preset this configuration came from (a label only).
    pub preset: String,
    /// Occupancy channels, one per structure (7: [`Structure::COUNT`]).
    pub out_dim: i64,
    /// Length of the diagnosis vector (6: [`Defect::COUNT`]).
    pub type_dim: i64,
    /// Length of the type code z_t produced by the type encoder.
    pub z_t_dim: i64,
    /// Channels of each latent shape grid (z_s and z_ds). Must equal the
    /// flow/correction positional encoding's size `3 (2 pe_flow_freqs + 1)`,
    /// because their input is the element-wise product of the two.
    pub z_s_dim: i64,
    /// Nodes per axis of the latent grids (reference `l_dim`), spanning
    /// [-1, 1] exactly (align_corners).
    pub latent_res: i64,
    /// Width of every hidden layer (reference `latent_dim`).
    pub width: i64,
    /// Hidden `width -> width` layers of the type encoder and decoder.
    pub type_mlp_layers: i64,
    /// Hidden layers of the flow (velocity) network D.
    pub flow_mlp_layers: i64,
    /// Hidden layers of the correction network C.
    pub correction_mlp_layers: i64,
    /// Frequencies of the type decoder's positional encoding (39 dims for 6).
    pub pe_type_freqs: i64,
    /// Frequencies of the flow and correction encodings (27 dims for 4).
    pub pe_flow_freqs: i64,
    /// Forward Euler steps of the flow.
    pub euler_steps: i64,
    /// Euler step size h; the reference integrates t in [0, 1]
    /// (`euler_steps * step_size = 1`).
    pub step_size: f64,
    /// Instance-normalise each latent grid (per channel, over its spatial
    /// nodes, no affine, eps 1e-5) before sampling it.
    pub instance_norm: bool,
    /// Lipschitz-bounded type decoder layers (and the regulariser's bound).
    pub lipschitz: bool,
    /// SDF4CHD or a baseline (configs written before baselines existed are
    /// SDF4CHD).
    #[serde(default)]
    pub architecture: Architecture,
}

fn unknown_preset(name: &str) -> Error {
    Error::Parse(format!(
        "unknown network preset '{name}' (presets: {})",
        PRESETS.join(", ")
    ))
}

impl NetworkConfig {
    /// The reference implementation's configuration: 7 outputs, 6 defects,
    /// z_t 32, z_s 27 on a 4^3 grid, width 512, 6 hidden layers in every
    /// MLP, PE with 6 (type) and 4 (flow, correction) frequencies, 5 Euler
    /// steps of 0.2, instance norm and Lipschitz layers on. 6,394,931
    /// parameters.
    pub fn paper() -> NetworkConfig {
        NetworkConfig {
            preset: "paper".into(),
            out_dim: Structure::COUNT as i64,
            type_dim: Defect::COUNT as i64,
            z_t_dim: 32,
            z_s_dim: 27,
            latent_res: 4,
            width: 512,
            type_mlp_layers: 6,
            flow_mlp_layers: 6,
            correction_mlp_layers: 6,
            pe_type_freqs: 6,
            pe_flow_freqs: 4,
            euler_steps: 5,
            step_size: 0.2,
            instance_norm: true,
            lipschitz: true,
            architecture: Architecture::Sdf4chd,
        }
    }

    /// A CPU-sized model: width 128 and 4 hidden layers per MLP, everything
    /// else as [`paper`](Self::paper) (same encodings, z_t 32, grid
    /// 27 x 4 x 4 x 4, 5 Euler steps of 0.2, instance norm, Lipschitz).
    /// 287,025 parameters.
    ///
    /// Why these sizes: a training step evaluates the flow MLP 5 times per
    /// point, so its cost dominates. The hidden layers cost width^2 per
    /// point and layer: 4 x 128^2 is 1/24 of the paper's 6 x 512^2, i.e.
    /// about 1 MFLOP per point forward instead of about 22. Measured on a
    /// 2-core CPU (tests/network.rs), forward + backward of a batch of
    /// 4 shapes x 4096 points takes about 0.55 s, so an epoch over ~70
    /// subjects (18 batches) is about 10 s and 200 epochs take about half an
    /// hour; width 64 would halve that again but leaves the 71 input
    /// features of the type decoder (39 PE + 32 z_t) wider than its layers.
    /// The depth keeps the flow able to represent smooth, non-affine
    /// velocity fields over the coarse 4^3 latent grid.
    pub fn small() -> NetworkConfig {
        NetworkConfig {
            preset: "small".into(),
            width: 128,
            type_mlp_layers: 4,
            flow_mlp_layers: 4,
            correction_mlp_layers: 4,
            ..NetworkConfig::paper()
        }
    }

    /// `base` with the flow replaced by one predicted displacement (see the
    /// module docs).
    pub fn displacement(base: NetworkConfig) -> NetworkConfig {
        NetworkConfig {
            preset: format!("{}-displacement", base.preset),
            euler_steps: 1,
            step_size: 1.0,
            ..base
        }
    }

    /// `base` turned into one of the paper's baselines: NDF keeps every
    /// size (its T_dec simply loses the type input); the DeepSDFs use
    /// T_dec's width and depth (the paper preset's 8 x 512 is DeepSDF's own
    /// size) without the Lipschitz layers, which belong to our method.
    pub fn baseline(base: NetworkConfig, architecture: Architecture) -> NetworkConfig {
        NetworkConfig {
            preset: format!("{}-{}", base.preset, architecture.name()),
            lipschitz: base.lipschitz && !architecture.decodes_shape(),
            architecture,
            ..base
        }
    }

    /// The preset named `name` (one of [`PRESETS`]).
    pub fn from_preset(name: &str) -> Result<NetworkConfig> {
        let (base, variant) = name.split_once('-').unwrap_or((name, ""));
        let base = match base {
            "paper" => NetworkConfig::paper(),
            "small" => NetworkConfig::small(),
            _ => return Err(unknown_preset(name)),
        };
        match variant {
            "" => Ok(base),
            "displacement" => Ok(NetworkConfig::displacement(base)),
            "ndf" => Ok(NetworkConfig::baseline(base, Architecture::Ndf)),
            "deepsdf" => Ok(NetworkConfig::baseline(base, Architecture::Deepsdf)),
            "cdeepsdf" => Ok(NetworkConfig::baseline(base, Architecture::Cdeepsdf)),
            _ => Err(unknown_preset(name)),
        }
    }

    /// The decoder layer whose input gets the decoder's input concatenated
    /// again (DeepSDF's `latent_in`, layer 4 of 8): the middle layer for the
    /// DeepSDFs, none otherwise.
    pub fn decoder_skip_layer(&self) -> Option<usize> {
        self.architecture
            .decodes_shape()
            .then_some((self.type_mlp_layers as usize + 2) / 2)
    }

    /// Width of the implicit decoder's input: PE6 of the point, plus z_t
    /// when the architecture has a type input, plus the sampled shape grid
    /// for the DeepSDFs.
    pub fn decoder_input_dim(&self) -> i64 {
        let a = self.architecture;
        NetworkConfig::pe_dim(self.pe_type_freqs)
            + if a.has_type_input() { self.z_t_dim } else { 0 }
            + if a.decodes_shape() { self.z_s_dim } else { 0 }
    }

    /// True when the model has a type template to mesh (SDF4CHD, NDF).
    pub fn has_template(&self) -> bool {
        self.architecture.has_flow()
    }

    /// Size of a positional encoding with `freqs` frequencies:
    /// x plus a sin and a cos per frequency, 3 values each.
    pub fn pe_dim(freqs: i64) -> i64 {
        3 * (2 * freqs + 1)
    }

    /// Upper bounds, far above every preset (width 512, 6 layers, 5 Euler
    /// steps): a config of width 20000 or 2e9 Euler steps would allocate
    /// gigabytes or run for ever before its weights could be checked.
    fn check_upper_bounds(&self) -> Result<()> {
        let at_most = [
            ("z_t_dim", self.z_t_dim, 4096),
            ("latent_res", self.latent_res, 64),
            ("width", self.width, 4096),
            ("type_mlp_layers", self.type_mlp_layers, 64),
            ("flow_mlp_layers", self.flow_mlp_layers, 64),
            ("correction_mlp_layers", self.correction_mlp_layers, 64),
            ("pe_type_freqs", self.pe_type_freqs, 32),
            ("pe_flow_freqs", self.pe_flow_freqs, 32),
            ("euler_steps", self.euler_steps, 1000),
        ];
        if let Some((name, v, max)) = at_most.iter().find(|(_, v, max)| v > max) {
            return Err(Error::Invalid(format!(
                "network config: {name} is {v}, more than the {max} any usable network has (a corrupt or hand-edited config.json?)"
            )));
        }
        Ok(())
    }

    /// Checks that every size is usable and consistent.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("z_t_dim", self.z_t_dim),
            ("z_s_dim", self.z_s_dim),
            ("latent_res", self.latent_res),
            ("width", self.width),
            ("euler_steps", self.euler_steps),
        ];
        for (name, v) in positive {
            if v <= 0 {
                return Err(Error::Invalid(format!(
                    "network config: {name} must be positive, got {v}"
                )));
            }
        }
        let non_negative = [
            ("type_mlp_layers", self.type_mlp_layers),
            ("flow_mlp_layers", self.flow_mlp_layers),
            ("correction_mlp_layers", self.correction_mlp_layers),
            ("pe_type_freqs", self.pe_type_freqs),
            ("pe_flow_freqs", self.pe_flow_freqs),
        ];
        for (name, v) in non_negative {
            if v < 0 {
                return Err(Error::Invalid(format!(
                    "network config: {name} must not be negative, got {v}"
                )));
            }
        }
        self.check_upper_bounds()?;
        if self.out_dim != Structure::COUNT as i64 {
            return Err(Error::Invalid(format!(
                "network config: out_dim must be {} (one channel per structure), got {}",
                Structure::COUNT,
                self.out_dim
            )));
        }
        if self.type_dim != Defect::COUNT as i64 {
            return Err(Error::Invalid(format!(
                "network config: type_dim must be {} (the diagnosis vector), got {}",
                Defect::COUNT,
                self.type_dim
            )));
        }
        if self.latent_res < 2 {
            return Err(Error::Invalid(format!(
                "network config: latent_res must be at least 2 (grid nodes on both faces of the cube), got {}",
                self.latent_res
            )));
        }
        let pe = NetworkConfig::pe_dim(self.pe_flow_freqs);
        if self.z_s_dim != pe {
            return Err(Error::Invalid(format!(
                "network config: z_s_dim ({}) must equal the flow encoding's size 3*(2*pe_flow_freqs+1) = {pe}: \
                 the flow input is their element-wise product",
                self.z_s_dim
            )));
        }
        if !(self.step_size.is_finite() && self.step_size > 0.0) {
            return Err(Error::Invalid(format!(
                "network config: step_size must be positive and finite, got {}",
                self.step_size
            )));
        }
        Ok(())
    }
}
