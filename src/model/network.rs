//! The SDF4CHD networks (libtorch through tch, CPU, `Kind::Float`).
//!
//! ```text
//!  diagnosis d [B,6] --T_enc--> z_t [B,32] ----------------------------.
//!                                                                      v
//!  p [B,N,3] --flow^-1(z_s)--> tanh --> p_t --PE6--> cat[39, z_t 32] --T_dec--> s0 [B,N,7]
//!      |                                                                           |
//!      '------------------ C(PE4(p) * z_ds(p)) --> ds [B,N,1] ------------ s1 = s0 + ds
//!  outputs: act(s0), act(s1)
//! ```
//!
//! Conventions:
//! - **Points** are `[.., 3]` tensors in the network cube [-1, 1]^3 (see
//!   [`crate::base::anatomy::CubeMapping`]). Component 0 is sampled along the
//!   latent grid's *last* axis (W), component 1 along H, component 2 along
//!   D, exactly as `torch.nn.functional.grid_sample`: a grid stored as
//!   `[C, D, H, W]` is indexed `grid[c, z, y, x]` by a point `(x, y, z)`.
//!   Training samples must therefore stack their coordinates in the order
//!   that makes component 0 the grid's last axis (the reference stacks
//!   voxel indices as (z, y, x) for a volume stored (x, y, z)).
//! - **Latent grids** `[B, 27, R, R, R]` (R = 4): node i of an axis sits at
//!   `-1 + 2 i / (R - 1)` (align_corners), so the nodes span the cube
//!   exactly; outside it the grid is clamped (border padding). Each grid is
//!   instance-normalised (per channel over its R^3 nodes, biased variance,
//!   eps 1e-5, no affine) before it is sampled, as InstanceNorm3d.
//! - **Positional encoding** `cat[x, sin(2^k x), cos(2^k x) for k < L]`
//!   (no factor pi), then `* 2 + 2.01`: strictly positive inside the cube.
//! - **Flow**: stationary velocity field, forward Euler; the inverse
//!   (patient -> type space) uses the same steps with the velocity negated,
//!   so it is approximate (O(h) after T = 1).
//! - **Parameter groups**: the type part (encoder + decoder) lives under the
//!   VarStore sub-path [`TYPE_PATH`] with optimiser group [`TYPE_GROUP`],
//!   the shape part (flow + correction) under [`SHAPE_PATH`], group
//!   [`SHAPE_GROUP`]. Latent codes are not created here.
//!
//! Choices where the paper, the reference code and tch disagree:
//! - The paper text says leaky ReLU slope 0.02 everywhere; the reference
//!   code (followed here, not the paper) uses 0.02 after the type encoder's first layer,
//!   0.01 in the rest of the type networks and 0.2 in the flow and
//!   correction networks.
//! - The Lipschitz scale `min(1, softplus(c) / rowsum|W|)` is computed as
//!   `softplus(c) / max(rowsum|W|, softplus(c))`: the same value and
//!   gradient, without a division by zero for an all-zero row.
//! - The flow network's unused z_t argument is dropped (not copied).
//! - The latent codes (the reference's `nn.Embedding(max_norm = 1)` with
//!   kaiming-normal init) belong to the trainer, not to this module.
//! - PyTorch's default `nn.Linear` init (kaiming-uniform with a = sqrt(5),
//!   i.e. weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in))) is set
//!   explicitly for the flow and correction networks: tch's default
//!   `nn::linear` draws weights with the ReLU gain, U(-sqrt(6/fan_in), ..),
//!   which is sqrt(6) times wider, so it does *not* match PyTorch.
//!
//! Leaky ReLU with a slope other than 0.01 is `(1 - slope) relu(x) + slope x`
//! (see [`leaky_relu`]; correct for 0 < slope < 1).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::model::config::NetworkConfig;
use crate::Result;

/// VarStore sub-path of the type encoder and decoder.
pub const TYPE_PATH: &str = "type";
/// VarStore sub-path of the flow and correction networks.
pub const SHAPE_PATH: &str = "shape";
/// Optimiser group (`nn::Path::set_group`) of the type parameters.
pub const TYPE_GROUP: usize = 0;
/// Optimiser group of the shape parameters.
pub const SHAPE_GROUP: usize = 1;

/// `InstanceNorm3d` epsilon.
pub const INSTANCE_NORM_EPS: f64 = 1e-5;

/// Fourier positional encoding of points `x` (`[.., 3]`) with `freqs`
/// frequencies: `cat[x, sin(x), cos(x), sin(2x), cos(2x), ..,
/// sin(2^(L-1) x), cos(2^(L-1) x)] * 2 + 2.01`, `[.., 3 (2L + 1)]`
/// (39 for L = 6, 27 for L = 4). Within the cube every value lies in
/// [0.01, 4.01].
pub fn positional_encoding(x: &Tensor, freqs: i64) -> Tensor {
    let mut parts = Vec::with_capacity(1 + 2 * freqs.max(0) as usize);
    parts.push(x.shallow_clone());
    for k in 0..freqs {
        let xk = x * 2f64.powi(k as i32);
        parts.push(xk.sin());
        parts.push(xk.cos());
    }
    Tensor::cat(&parts, -1) * 2.0 + 2.01
}

/// The reference's output activation `max(min(x, 0.05 x + 0.99), 0.05 x)`:
/// identity on [0, 1.0421], slope 0.05 outside (no sigmoid).
pub fn output_activation(x: &Tensor) -> Tensor {
    x.minimum(&(x * 0.05 + 0.99)).maximum(&(x * 0.05))
}

/// Leaky ReLU with any slope: tch's `leaky_relu` is fixed at 0.01 (used as
/// is for 0.01); other slopes call `at::leaky_relu(x, slope)` through the
/// C++ shim in [`crate::ffi::torch_ops`], the same fused kernel. (Composites were
/// measured slower on 2 cores, 16,384 x 128, forward + backward: about 15 ms
/// for `maximum(x, a x)`, 4 ms for `(1-a) relu(x) + a x`, 0.5 ms fused.)
pub fn leaky_relu(x: &Tensor, slope: f64) -> Tensor {
    if slope == 0.01 {
        x.leaky_relu()
    } else {
        crate::ffi::torch_ops::leaky_relu(x, slope)
    }
}

/// Per-channel instance normalisation of latent grids `[B, C, D, H, W]` over
/// their spatial nodes (biased variance, eps 1e-5, no affine).
pub fn instance_norm(z: &Tensor) -> Tensor {
    assert_eq!(
        z.dim(),
        5,
        "instance_norm: expected a [B, C, D, H, W] grid, got {:?}",
        z.size()
    );
    let dims: &[i64] = &[2, 3, 4];
    let centred = z - z.mean_dim(dims, true, Kind::Float);
    let var = (&centred * &centred).mean_dim(dims, true, Kind::Float);
    centred / (var + INSTANCE_NORM_EPS).sqrt()
}

/// Trilinear lookup of latent grids `grid` `[B, C, D, H, W]` at points `p`
/// `[B, N, 3]` in [-1, 1]: returns `[B, N, C]`. torch's `grid_sampler`,
/// align_corners = true (nodes at -1 and 1), border padding (clamped outside
/// the cube). Point component 0 indexes W (the last axis), 1 indexes H,
/// 2 indexes D.
pub fn sample_grid(grid: &Tensor, p: &Tensor) -> Tensor {
    let gs = grid.size();
    let ps = p.size();
    assert!(
        gs.len() == 5 && ps.len() == 3 && ps[2] == 3 && gs[0] == ps[0],
        "sample_grid: expected grid [B, C, D, H, W] and points [B, N, 3], got {gs:?} and {ps:?}"
    );
    let (b, c, n) = (gs[0], gs[1], ps[1]);
    // mode 0 = (tri)linear, padding 1 = border.
    let out = grid.grid_sampler(&p.view([b, n, 1, 1, 3]), 0, 1, true);
    out.view([b, c, n]).permute([0, 2, 1])
}

fn xavier_uniform(in_dim: i64, out_dim: i64) -> nn::Init {
    let bound = (6.0 / (in_dim + out_dim) as f64).sqrt();
    nn::Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// PyTorch's default `nn.Linear` init: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
/// for weights (kaiming-uniform, a = sqrt(5)) and biases.
fn torch_default_linear(p: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Linear {
    let bound = 1.0 / (in_dim as f64).sqrt();
    let init = nn::Init::Uniform {
        lo: -bound,
        up: bound,
    };
    nn::linear(
        p,
        in_dim,
        out_dim,
        nn::LinearConfig {
            ws_init: init,
            bs_init: Some(init),
            bias: true,
        },
    )
}

fn linear_params(layers: &[nn::Linear]) -> Vec<Tensor> {
    let mut v = Vec::new();
    for l in layers {
        v.push(l.ws.shallow_clone());
        if let Some(b) = &l.bs {
            v.push(b.shallow_clone());
        }
    }
    v
}

/// A plain MLP: `in -> width`, `hidden x (width -> width)`, `width -> out`,
/// leaky ReLU after every layer but the last (`first_slope` after the first,
/// `slope` after the others).
#[derive(Debug)]
struct Mlp {
    layers: Vec<nn::Linear>,
    first_slope: f64,
    slope: f64,
}

impl Mlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h);
            if i < last {
                h = leaky_relu(&h, if i == 0 { self.first_slope } else { self.slope });
            }
        }
        h
    }
}

/// The `(in, out)` shapes of an MLP's Linear layers: `in -> width`,
/// `hidden` x `width -> width`, `width -> out`.
pub fn layer_dims(in_dim: i64, width: i64, hidden: i64, out_dim: i64) -> Vec<(i64, i64)> {
    let mut dims = vec![(in_dim, width)];
    dims.extend((0..hidden).map(|_| (width, width)));
    dims.push((width, out_dim));
    dims
}

/// The Linear weights (biases, skip inputs and Lipschitz scales aside) that
/// a network of `cfg` holds: a lower bound on its parameters, cheap to
/// compute before anything is built, so a config whose network cannot fit
/// its weights file is refused before it allocates (see
/// `checkpoint::load`).
pub fn weight_count_lower_bound(cfg: &NetworkConfig) -> u128 {
    let arch = cfg.architecture;
    let mut mlps = vec![(cfg.decoder_input_dim(), cfg.type_mlp_layers, cfg.out_dim)];
    if arch.has_type_input() {
        mlps.push((cfg.type_dim, cfg.type_mlp_layers, cfg.z_t_dim));
    }
    if arch.has_flow() {
        mlps.push((cfg.z_s_dim, cfg.flow_mlp_layers, 3));
    }
    if arch.has_correction() {
        mlps.push((cfg.z_s_dim, cfg.correction_mlp_layers, 1));
    }
    mlps.into_iter()
        .flat_map(|(i, hidden, o)| layer_dims(i, cfg.width, hidden, o))
        .map(|(a, b)| a.max(0) as u128 * b.max(0) as u128)
        .sum()
}

/// T_enc: diagnosis `[B, 6]` -> z_t `[B, 32]`. Linear(6, w), leaky 0.02,
/// hidden x [Linear(w, w), leaky 0.01], Linear(w, 32). Xavier-uniform
/// weights, zero biases.
#[derive(Debug)]
pub struct TypeEncoder {
    mlp: Mlp,
}

impl TypeEncoder {
    pub fn new(p: &nn::Path, cfg: &NetworkConfig) -> TypeEncoder {
        let layers = layer_dims(cfg.type_dim, cfg.width, cfg.type_mlp_layers, cfg.z_t_dim)
            .into_iter()
            .enumerate()
            .map(|(i, (a, b))| {
                let c = nn::LinearConfig {
                    ws_init: xavier_uniform(a, b),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                };
                nn::linear(p / format!("l{i}"), a, b, c)
            })
            .collect();
        TypeEncoder {
            mlp: Mlp {
                layers,
                first_slope: 0.02,
                slope: 0.01,
            },
        }
    }

    pub fn forward(&self, diagnosis: &Tensor) -> Tensor {
        self.mlp.forward(diagnosis)
    }

    pub fn parameters(&self) -> Vec<Tensor> {
        linear_params(&self.mlp.layers)
    }
}

/// A linear layer with a learned bound on its infinity-norm Lipschitz
/// constant (Liu et al. 2022): `W' = W * min(1, softplus(c) / rowsum|W|)`
/// row-wise, so every row of `W'` has abs-sum at most `softplus(c)`; one
/// scalar `c` per layer, initialised to the largest row abs-sum of the
/// Xavier-uniform `W`; zero bias. With `c = None` it is a plain linear layer.
#[derive(Debug)]
pub struct LipLinear {
    /// `[out, in]`.
    pub ws: Tensor,
    /// `[out]`.
    pub bs: Tensor,
    /// 0-dim; `None` when the Lipschitz bound is switched off.
    pub c: Option<Tensor>,
}

impl LipLinear {
    pub fn new(p: &nn::Path, in_dim: i64, out_dim: i64, lipschitz: bool) -> LipLinear {
        let ws = p.var(
            "weight",
            &[out_dim, in_dim],
            xavier_uniform(in_dim, out_dim),
        );
        let bs = p.var("bias", &[out_dim], nn::Init::Const(0.0));
        let c = lipschitz.then(|| {
            let init = tch::no_grad(|| ws.abs().sum_dim_intlist(1, false, Kind::Float).max());
            p.var_copy("c", &init)
        });
        LipLinear { ws, bs, c }
    }

    /// `softplus(c)`, the bound on this layer's infinity-norm Lipschitz
    /// constant (`None` when switched off).
    pub fn bound(&self) -> Option<Tensor> {
        self.c.as_ref().map(|c| c.softplus())
    }

    /// The weight actually applied, `W'`.
    pub fn effective_weight(&self) -> Tensor {
        match self.bound() {
            Some(sp) => {
                let rowsum = self.ws.abs().sum_dim_intlist(1, true, Kind::Float);
                // == min(1, sp / rowsum), without dividing by a zero row sum.
                &self.ws * (&sp / rowsum.maximum(&sp))
            }
            None => self.ws.shallow_clone(),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.effective_weight(), Some(&self.bs))
    }

    pub fn parameters(&self) -> Vec<Tensor> {
        let mut v = vec![self.ws.shallow_clone(), self.bs.shallow_clone()];
        v.extend(self.c.iter().map(|c| c.shallow_clone()));
        v
    }
}

/// T_dec, the implicit decoder of every architecture: `cat[PE6(p_t) (39),
/// z_t (32)] = 71 -> w` for SDF4CHD (PE6 alone for NDF, `cat[PE6(p),
/// (z_t,) z_s(p) (27)]` for the DeepSDFs), hidden x (w -> w), `w -> 7`,
/// Lipschitz layers (when configured), leaky ReLU 0.01 between layers, 7
/// raw occupancy channels (before [`output_activation`]). With a skip layer
/// ([`NetworkConfig::decoder_skip_layer`]) that layer's input is
/// `cat[h, input]`.
#[derive(Debug)]
pub struct TypeDecoder {
    pub layers: Vec<LipLinear>,
    pe_freqs: i64,
    skip: Option<usize>,
}

impl TypeDecoder {
    pub fn new(p: &nn::Path, cfg: &NetworkConfig) -> TypeDecoder {
        let in_dim = cfg.decoder_input_dim();
        let skip = cfg.decoder_skip_layer();
        let layers = layer_dims(in_dim, cfg.width, cfg.type_mlp_layers, cfg.out_dim)
            .into_iter()
            .enumerate()
            .map(|(i, (a, b))| {
                let a = if Some(i) == skip { a + in_dim } else { a };
                LipLinear::new(&(p / format!("l{i}")), a, b, cfg.lipschitz)
            })
            .collect();
        TypeDecoder {
            layers,
            pe_freqs: cfg.pe_type_freqs,
            skip,
        }
    }

    /// `p_t` `[B, N, 3]` (type space), `z_t` `[B, z_t_dim]` -> `[B, N, 7]`.
    pub fn forward(&self, p_t: &Tensor, z_t: &Tensor) -> Tensor {
        self.forward_with(p_t, Some(z_t), None)
    }

    /// The decoder on `cat[PE(p), z_t (per shape, when given), features
    /// (per point `[B, N, F]`, when given)]`.
    pub fn forward_with(
        &self,
        p: &Tensor,
        z_t: Option<&Tensor>,
        features: Option<&Tensor>,
    ) -> Tensor {
        let (b, n) = (p.size()[0], p.size()[1]);
        let mut parts = vec![positional_encoding(p, self.pe_freqs)];
        if let Some(z_t) = z_t {
            parts.push(z_t.unsqueeze(1).expand([b, n, z_t.size()[1]], false));
        }
        if let Some(f) = features {
            parts.push(f.shallow_clone());
        }
        let input = Tensor::cat(&parts, -1);
        let mut h = input.shallow_clone();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            if Some(i) == self.skip {
                h = Tensor::cat(&[&h, &input], -1);
            }
            h = layer.forward(&h);
            if i < last {
                h = h.leaky_relu();
            }
        }
        h
    }

    /// `prod_i softplus(c_i)` over the layers: the bound on the decoder's
    /// Lipschitz constant (the loss adds 1e-8 times it). A zero scalar when
    /// the Lipschitz layers are switched off, so the loss term vanishes.
    pub fn lipschitz_bound(&self) -> Tensor {
        let mut bound: Option<Tensor> = None;
        for sp in self.layers.iter().filter_map(|l| l.bound()) {
            bound = Some(match bound {
                Some(b) => b * sp,
                None => sp,
            });
        }
        bound.unwrap_or_else(|| Tensor::zeros([], (Kind::Float, self.layers[0].ws.device())))
    }

    pub fn parameters(&self) -> Vec<Tensor> {
        self.layers.iter().flat_map(|l| l.parameters()).collect()
    }
}

/// An MLP fed with `PE(p) * z(p)`, the element-wise product of the point's
/// positional encoding and the latent grid sampled at the point; leaky ReLU
/// 0.2; PyTorch default init. Used as the flow's velocity network D
/// (output 3) and as the correction network C (output 1).
#[derive(Debug)]
pub struct GridConditionedMlp {
    mlp: Mlp,
    pe_freqs: i64,
}

impl GridConditionedMlp {
    fn new(p: &nn::Path, cfg: &NetworkConfig, hidden: i64, out_dim: i64) -> GridConditionedMlp {
        let layers = layer_dims(cfg.z_s_dim, cfg.width, hidden, out_dim)
            .into_iter()
            .enumerate()
            .map(|(i, (a, b))| torch_default_linear(&(p / format!("l{i}")), a, b))
            .collect();
        GridConditionedMlp {
            mlp: Mlp {
                layers,
                first_slope: 0.2,
                slope: 0.2,
            },
            pe_freqs: cfg.pe_flow_freqs,
        }
    }

    /// `p` `[B, N, 3]`, `grid` `[B, C, R, R, R]` *already normalised*.
    pub fn forward(&self, p: &Tensor, grid: &Tensor) -> Tensor {
        self.mlp
            .forward(&(positional_encoding(p, self.pe_freqs) * sample_grid(grid, p)))
    }

    pub fn parameters(&self) -> Vec<Tensor> {
        linear_params(&self.mlp.layers)
    }
}

/// The velocity network D: `[B, N, 3]` -> `[B, N, 3]`.
pub type FlowNet = GridConditionedMlp;
/// The correction network C: `[B, N, 3]` -> `[B, N, 1]`.
pub type CorrectionNet = GridConditionedMlp;

/// The whole model: SDF4CHD, or one of the baselines with the parts its
/// [`Architecture`] has (see [`crate::model::config`]).
#[derive(Debug)]
pub struct Sdf4chd {
    pub cfg: NetworkConfig,
    /// SDF4CHD and CDeepSDF.
    pub type_encoder: Option<TypeEncoder>,
    pub type_decoder: TypeDecoder,
    /// SDF4CHD and NDF.
    pub flow_net: Option<FlowNet>,
    /// SDF4CHD.
    pub correction: Option<CorrectionNet>,
}

impl Sdf4chd {
    /// Builds the model under `root`: `root/type/{encoder,decoder}` (group
    /// [`TYPE_GROUP`]) and `root/shape/{flow,correction}` (group
    /// [`SHAPE_GROUP`]), the parts its architecture has.
    pub fn new(root: &nn::Path, cfg: &NetworkConfig) -> Result<Sdf4chd> {
        cfg.validate()?;
        let arch = cfg.architecture;
        let t = root.set_group(TYPE_GROUP) / TYPE_PATH;
        let s = root.set_group(SHAPE_GROUP) / SHAPE_PATH;
        Ok(Sdf4chd {
            cfg: cfg.clone(),
            type_encoder: arch
                .has_type_input()
                .then(|| TypeEncoder::new(&(&t / "encoder"), cfg)),
            type_decoder: TypeDecoder::new(&(&t / "decoder"), cfg),
            flow_net: arch
                .has_flow()
                .then(|| GridConditionedMlp::new(&(&s / "flow"), cfg, cfg.flow_mlp_layers, 3)),
            correction: arch.has_correction().then(|| {
                GridConditionedMlp::new(&(&s / "correction"), cfg, cfg.correction_mlp_layers, 1)
            }),
        })
    }

    /// An error naming the model's architecture when it has no type
    /// template (the DeepSDFs), for the commands that mesh templates.
    pub fn require_template(&self) -> Result<()> {
        if self.cfg.has_template() {
            Ok(())
        } else {
            Err(crate::Error::Invalid(format!(
                "preset '{}' is a {} baseline: it decodes each shape directly and has no type \
                 template to mesh or flow (use an sdf4chd or ndf model)",
                self.cfg.preset,
                self.cfg.architecture.name()
            )))
        }
    }

    /// z_t of a batch of diagnoses `[B, 6]`; `None` without a type input.
    fn type_code(&self, diagnosis: &Tensor) -> Option<Tensor> {
        self.type_encoder.as_ref().map(|e| e.forward(diagnosis))
    }

    /// Instance-normalises a latent grid when the config asks for it.
    pub fn prepare_grid(&self, z: &Tensor) -> Tensor {
        // Any cubic resolution: fitting may use a finer code than training.
        let s = z.size();
        assert!(
            s.len() == 5 && s[1] == self.cfg.z_s_dim && s[2] >= 2 && s[2] == s[3] && s[3] == s[4],
            "latent grid: expected [B, {}, R, R, R] with R >= 2, got {s:?}",
            self.cfg.z_s_dim
        );
        if self.cfg.instance_norm {
            instance_norm(z)
        } else {
            z.shallow_clone()
        }
    }

    /// Flows points `p` `[B, N, 3]` with the raw shape grid `z_s`:
    /// `euler_steps` forward Euler steps of `step_size`; `inverse` (patient
    /// -> type space) negates the velocity.
    pub fn flow(&self, p: &Tensor, z_s: &Tensor, inverse: bool) -> Tensor {
        self.flow_with(p, z_s, inverse, self.cfg.euler_steps, self.cfg.step_size)
    }

    /// [`flow`](Self::flow) with an explicit number of steps and step size.
    /// The identity for the DeepSDFs (they have no flow).
    pub fn flow_with(&self, p: &Tensor, z_s: &Tensor, inverse: bool, steps: i64, h: f64) -> Tensor {
        let Some(flow_net) = &self.flow_net else {
            return p.shallow_clone();
        };
        let grid = self.prepare_grid(z_s);
        let dt = if inverse { -h } else { h };
        let mut x = p.shallow_clone();
        for _ in 0..steps {
            x = &x + flow_net.forward(&x, &grid) * dt;
        }
        x
    }

    /// `p` `[B, N, 3]` (patient space), `diagnosis` `[B, 6]`, raw grids
    /// `z_s`, `z_ds` `[B, 27, 4, 4, 4]` -> `(act(s0), act(s1))`, each
    /// `[B, N, 7]`: s0 is the type template at the inversely flowed point,
    /// s1 adds the correction C(p) to every channel (s1 = s0 for the
    /// baselines, which have no correction). The DeepSDFs decode
    /// `T_dec(cat[PE6(p), (z_t,) z_s(p)])` directly.
    pub fn forward(
        &self,
        p: &Tensor,
        diagnosis: &Tensor,
        z_s: &Tensor,
        z_ds: &Tensor,
    ) -> (Tensor, Tensor) {
        self.forward_flowed(p, &self.flow(p, z_s, true), diagnosis, z_s, z_ds)
    }

    /// [`forward`](Self::forward) after the inverse flow: `flowed` is
    /// `flow(p, z_s, inverse)` (before the tanh), computed by the caller so
    /// that it can reuse the flowed points (the training loss's contact
    /// term).
    pub fn forward_flowed(
        &self,
        p: &Tensor,
        flowed: &Tensor,
        diagnosis: &Tensor,
        z_s: &Tensor,
        z_ds: &Tensor,
    ) -> (Tensor, Tensor) {
        let z_t = self.type_code(diagnosis);
        let s0 = if self.cfg.architecture.decodes_shape() {
            let shape = sample_grid(&self.prepare_grid(z_s), p);
            self.type_decoder
                .forward_with(p, z_t.as_ref(), Some(&shape))
        } else {
            self.type_decoder
                .forward_with(&flowed.tanh(), z_t.as_ref(), None)
        };
        let s1 = match &self.correction {
            Some(c) => &s0 + c.forward(p, &self.prepare_grid(z_ds)),
            None => s0.shallow_clone(),
        };
        (output_activation(&s0), output_activation(&s1))
    }

    /// The type template: `act(T_dec(T_enc(diagnosis), p))` for type-space
    /// points `p` `[B, N, 3]` -> `[B, N, 7]` (NDF: its one template,
    /// whatever the diagnosis). Panics for the DeepSDFs, which have none
    /// (callers check [`require_template`](Self::require_template)).
    pub fn type_template(&self, p: &Tensor, diagnosis: &Tensor) -> Tensor {
        assert!(
            self.cfg.has_template(),
            "{}",
            self.require_template().unwrap_err()
        );
        output_activation(&self.type_decoder.forward_with(
            p,
            self.type_code(diagnosis).as_ref(),
            None,
        ))
    }

    /// `prod_i softplus(c_i)` over the type decoder's layers (see
    /// [`TypeDecoder::lipschitz_bound`]).
    pub fn lipschitz_bound(&self) -> Tensor {
        self.type_decoder.lipschitz_bound()
    }

    /// The type encoder's and decoder's variables (shared with the VarStore).
    pub fn type_parameters(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> = self
            .type_encoder
            .iter()
            .flat_map(|e| e.parameters())
            .collect();
        v.extend(self.type_decoder.parameters());
        v
    }

    /// The flow's and correction's variables (shared with the VarStore).
    pub fn shape_parameters(&self) -> Vec<Tensor> {
        self.flow_net
            .iter()
            .chain(self.correction.iter())
            .flat_map(|m| m.parameters())
            .collect()
    }

    /// Number of scalar parameters of the network (latent codes excluded).
    pub fn parameter_count(&self) -> usize {
        self.type_parameters()
            .iter()
            .chain(self.shape_parameters().iter())
            .map(|t| t.numel())
            .sum()
    }
}

/// Number of scalars in every variable of `vs` (including any latent codes
/// a trainer put there).
pub fn parameter_count(vs: &nn::VarStore) -> usize {
    vs.variables().values().map(|t| t.numel()).sum()
}
