//! The flow stage: template vertices pushed through the NODE for a shape
//! code, and where the codes come from.
//!
//! Type space is the network cube; a template vertex `x` (mm) goes to
//! `to_mm(flow(atanh(to_cube(x)), z_s))`: training evaluates the template
//! at `tanh(flow^-1(p))`, so the template's own coordinates are the tanh of
//! the flowed ones, and the forward flow (type -> patient space, 5 Euler
//! steps) must start from their atanh. The reference's mesh generation
//! pushes the template coordinates with no atanh, which shrinks every
//! generated heart towards the cube's centre (by about 30 % in volume on
//! the shipped model: a training subject's own code gave 398 mL against
//! its 561 mL). Batched, without gradients.
//! The correction network is not used: it adds an occupancy offset, not a
//! displacement, so it cannot move vertices.
//!
//! Codes ([`CodeSource`]):
//! - `training-stats` (default, as the reference samples): each of the
//!   27 x 4^3 code elements drawn from N(mean, std^2) of that element over
//!   the training subjects' codes, times `sigma` around the mean.
//! - `training-span`: a Gaussian with the training codes' sample
//!   covariance, in their span: the mean plus `sigma` times a random
//!   combination `sum_k a_k (z_k - mean) / sqrt(n - 1)`, `a_k ~ N(0, 1)`.
//!   The elements keep their correlations, so a code varies the heart the
//!   way the training subjects do (its size and proportions); independent
//!   elements (`training-stats`) average those out after the grid's
//!   instance normalisation, and give hearts about as alike as the mean's.
//! - `prior`: N(0, sigma^2) per element. Every grid is instance-normalised
//!   before use, so the scale sigma does not change the shape: all prior
//!   draws are equally "typical", whatever sigma.
//! - a training subject's own code (`subject:<name>`), or a code fitted to
//!   a label map by `chdmesh fit` (`file:<codes.safetensors>`).

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Kind, Tensor};

use crate::base::anatomy::CubeMapping;
use crate::base::error::{Error, Result};
use crate::model::checkpoint::LoadedModel;
use crate::model::network::Sdf4chd;

/// Points per flow call.
pub const FLOW_BATCH: usize = 65_536;

/// The largest accepted code spread: beyond 10 standard deviations of the
/// training codes a sampled code describes nothing the model has seen.
pub const MAX_SIGMA: f64 = 10.0;

/// `sigma` is finite and in `[0, MAX_SIGMA]`.
pub fn check_sigma(sigma: f64) -> Result<()> {
    if sigma.is_finite() && (0.0..=MAX_SIGMA).contains(&sigma) {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "sigma must be between 0 and {MAX_SIGMA} (standard deviations of the training codes), got {sigma}"
        )))
    }
}

/// Where a subject's shape code comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum CodeSource {
    /// Per-element mean and standard deviation of the training codes.
    TrainingStats { sigma: f64 },
    /// The training codes' mean and sample covariance (in their span).
    TrainingSpan { sigma: f64 },
    /// N(0, sigma^2) per element.
    Prior { sigma: f64 },
    /// The code of a training subject (by name).
    Subject(String),
    /// A code file written by `chdmesh fit`.
    File(std::path::PathBuf),
}

impl CodeSource {
    pub fn describe(&self) -> String {
        match self {
            CodeSource::TrainingStats { sigma } => format!("training-stats (sigma {sigma})"),
            CodeSource::TrainingSpan { sigma } => format!("training-span (sigma {sigma})"),
            CodeSource::Prior { sigma } => format!("prior N(0, {sigma}^2)"),
            CodeSource::Subject(s) => format!("subject:{s}"),
            CodeSource::File(p) => format!("file:{}", p.display()),
        }
    }

    /// The sampled sources with their spread set to `sigma`; a training
    /// subject's or a file's code as it is.
    pub fn with_sigma(self, sigma: f64) -> CodeSource {
        match self {
            CodeSource::TrainingStats { .. } => CodeSource::TrainingStats { sigma },
            CodeSource::TrainingSpan { .. } => CodeSource::TrainingSpan { sigma },
            CodeSource::Prior { .. } => CodeSource::Prior { sigma },
            c => c,
        }
    }

    /// Whether codes are drawn at random (not a subject's or a file's).
    pub fn is_sampled(&self) -> bool {
        !matches!(self, CodeSource::Subject(_) | CodeSource::File(_))
    }
}

impl std::str::FromStr for CodeSource {
    type Err = Error;
    /// `training-stats`, `prior`, `subject:NAME` or `file:PATH` (sigma set separately).
    fn from_str(s: &str) -> Result<CodeSource> {
        match s {
            "training-stats" => Ok(CodeSource::TrainingStats { sigma: 1.0 }),
            "training-span" => Ok(CodeSource::TrainingSpan { sigma: 1.0 }),
            "prior" => Ok(CodeSource::Prior { sigma: 1.0 }),
            _ => {
                if let Some(name) = s.strip_prefix("subject:").filter(|n| !n.is_empty()) {
                    Ok(CodeSource::Subject(name.to_string()))
                } else if let Some(path) = s.strip_prefix("file:").filter(|n| !n.is_empty()) {
                    Ok(CodeSource::File(path.into()))
                } else {
                    Err(Error::Parse(format!(
                        "unknown code source '{s}' (expected training-stats, training-span, prior, subject:NAME or file:PATH)"
                    )))
                }
            }
        }
    }
}

impl CodeSource {
    /// Where a subject of this code is written: for a code file of
    /// `chdmesh fit`, the fitted map's frame, from the `placement.json`
    /// beside it (an error if it has none), unless `model_frame`; for any
    /// other code, and with `model_frame`, the model's (`None`).
    pub fn placement(
        &self,
        model_frame: bool,
    ) -> Result<Option<crate::model::fit::PlacementRecord>> {
        use crate::model::fit::{PlacementRecord, PLACEMENT_FILE};
        match self {
            CodeSource::File(codes) if !model_frame => {
                let path = codes.with_file_name(PLACEMENT_FILE);
                if !path.exists() {
                    return Err(Error::format(
                        codes,
                        format!(
                            "no {PLACEMENT_FILE} beside it, so the fitted map's frame is unknown \
                             (fitted before chdmesh recorded placements?): fit again, or keep the \
                             mesh in the model's frame"
                        ),
                    ));
                }
                PlacementRecord::read(&path).map(Some)
            }
            _ => Ok(None),
        }
    }

    /// Whether this model can give codes from this source (a training
    /// subject it has, a code file of its shape, two subjects for the
    /// training statistics): checked once the model is loaded and before
    /// the template stage or any output folder.
    pub fn check(&self, model: &LoadedModel) -> Result<()> {
        shape_code(model, self, 0, 0).map(|_| ())
    }
}

/// The shape code `[1, C, R, R, R]` of subject `index` (see the module docs).
pub fn shape_code(
    model: &LoadedModel,
    source: &CodeSource,
    seed: u64,
    index: usize,
) -> Result<Tensor> {
    let z = &model.z_s;
    let shape = z.size();
    let per: Vec<i64> = std::iter::once(1)
        .chain(shape[1..].iter().copied())
        .collect();
    let numel: usize = shape[1..].iter().product::<i64>() as usize;
    let normal = |rng: &mut ChaCha8Rng, count: usize| -> Vec<f32> {
        (0..count)
            .map(|_| <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng) as f32)
            .collect()
    };
    match source {
        CodeSource::Subject(name) => {
            let i = model
                .config
                .subjects
                .iter()
                .position(|s| s == name)
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "the model has no training subject '{name}' (it has {})",
                        model.config.subjects.len()
                    ))
                })?;
            Ok(z.get(i as i64).unsqueeze(0).detach().copy())
        }
        CodeSource::File(path) => Ok(crate::model::fit::load_codes(path, shape[1])?.0),
        CodeSource::Prior { sigma } => {
            let e = normal(&mut crate::base::rng::code_rng(seed, index), numel);
            Ok(Tensor::from_slice(&e).view(per.as_slice()) * *sigma)
        }
        CodeSource::TrainingStats { sigma } => {
            let flat = training_codes(z, "training-stats")?;
            let (mean, std) = tch::no_grad(|| {
                (
                    flat.mean_dim(0, false, Kind::Float),
                    flat.std_dim(0, false, false),
                )
            });
            let e =
                Tensor::from_slice(&normal(&mut crate::base::rng::code_rng(seed, index), numel));
            Ok((mean + std * e * *sigma).view(per.as_slice()))
        }
        CodeSource::TrainingSpan { sigma } => {
            let flat = training_codes(z, "training-span")?;
            let mean = tch::no_grad(|| flat.mean_dim(0, true, Kind::Float));
            let n = shape[0];
            let a = normal(&mut crate::base::rng::code_rng(seed, index), n as usize);
            let weights = Tensor::from_slice(&a).view([1, n]) / ((n - 1) as f64).sqrt();
            let code = tch::no_grad(|| &mean + weights.matmul(&(&flat - &mean)) * *sigma);
            Ok(code.view(per.as_slice()))
        }
    }
}

/// The training codes `z` as rows `[n, numel]` (detached); the `source`
/// needs at least two subjects.
fn training_codes(z: &Tensor, source: &str) -> Result<Tensor> {
    let n = z.size()[0];
    if n < 2 {
        return Err(Error::Invalid(format!(
            "{source} codes need a model trained on at least 2 subjects"
        )));
    }
    Ok(z.detach().view([n, -1]))
}

/// The largest |coordinate| that [`to_flow_space`] takes to atanh: a
/// template vertex on the cube's boundary (tanh's limit, never reached by
/// training points) is pushed from atanh(1 - 1e-6), about 7.25.
const TANH_LIMIT: f64 = 1.0 - 1e-6;

/// A template point's cube coordinates (tanh space) -> the flowed space the
/// forward flow starts from (see the module docs).
pub fn to_flow_space(p_t: [f64; 3]) -> [f64; 3] {
    p_t.map(|x| x.clamp(-TANH_LIMIT, TANH_LIMIT).atanh())
}

/// How far (in half extents of the model's cube, per axis) a pushed point
/// may land from the cube's centre. The flow starts from atanh of the
/// template's coordinates, up to 7.25 for a template vertex at the cube's
/// boundary (a poorly trained model's template reaches it), and a trained
/// flow moves points by a fraction of the cube; a point beyond twice that
/// comes from a broken checkpoint (weights scaled by 1e6 send vertices
/// about 1e7 half extents away) or a code far outside the prior, and would
/// make every later stage's grids absurd.
pub const MAX_PUSHED_REACH: f64 = 16.0;

/// Pushes points (mm) from type space to patient space with the shape code
/// `z_s` `[1, C, R, R, R]` (see the module docs). An error if any point
/// lands beyond [`MAX_PUSHED_REACH`] or is not finite.
pub fn push_points(
    model: &Sdf4chd,
    mapping: &CubeMapping,
    z_s: &Tensor,
    points_mm: &[[f64; 3]],
) -> Result<Vec<[f64; 3]>> {
    let mut out = Vec::with_capacity(points_mm.len());
    tch::no_grad(|| {
        for chunk in points_mm.chunks(FLOW_BATCH) {
            let flat: Vec<f32> = chunk
                .iter()
                .flat_map(|p| to_flow_space(mapping.to_cube(*p)).map(|x| x as f32))
                .collect();
            let p = Tensor::from_slice(&flat).view([1, chunk.len() as i64, 3]);
            let q = model
                .flow(&p, z_s, false)
                .to_kind(Kind::Double)
                .contiguous()
                .view([-1]);
            let mut v = vec![0f64; chunk.len() * 3];
            q.copy_data(&mut v, chunk.len() * 3);
            out.extend(v.chunks_exact(3).map(|c| mapping.to_mm([c[0], c[1], c[2]])));
        }
    });
    check_pushed_reach(mapping, &out)?;
    Ok(out)
}

/// [`MAX_PUSHED_REACH`] over pushed points (mm).
fn check_pushed_reach(mapping: &CubeMapping, pushed: &[[f64; 3]]) -> Result<()> {
    let reach = |p: &[f64; 3]| {
        let c = mapping.to_cube(*p);
        c.iter().fold(0.0f64, |m, x| {
            if x.is_finite() {
                m.max(x.abs())
            } else {
                f64::INFINITY
            }
        })
    };
    let beyond = pushed
        .iter()
        .filter(|p| reach(p) > MAX_PUSHED_REACH)
        .count();
    if beyond == 0 {
        return Ok(());
    }
    let farthest = pushed.iter().map(reach).fold(0.0f64, f64::max);
    Err(Error::FlowDiverged {
        beyond,
        of: pushed.len(),
        farthest,
        limit: MAX_PUSHED_REACH,
    })
}
