//! MAP fitting of an unseen anatomy (the reference's `test_gen.fit`): the
//! network frozen, the diagnosis given, only the shape code z_s and the
//! correction code z_ds optimised.
//!
//! - Codes start from N(0, 0.01^2) (ChaCha8 under the seed), on a
//!   `code_res`^3 grid: 4 as in training, or larger (the paper's Table 3
//!   enlarges the code at fit time; the networks sample any grid).
//! - Loss per iteration, on freshly drawn points ([`sample_points`]):
//!   `MSE(s0, occ) + 3 mean((s1 - occ)^2 (occ + 1)) + 1e-4 (mean z_s^2 + mean z_ds^2) / 2`.
//! - Adam (betas 0.5, 0.999) at lr 0.01, with PyTorch's ReduceLROnPlateau
//!   (factor 0.6, patience 15, relative threshold 1e-4) stepped on every
//!   iteration's loss; 260 iterations; 32,768 points per iteration.
//!
//! Deterministic: the codes and every iteration's points come from the
//! seed; torch runs nothing random.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Kind, Tensor};

use crate::base::anatomy::{Defect, Diagnosis};
use crate::base::error::{Error, Result};
use crate::base::rng::step_rng;
use crate::labelmap::LabelMap;
use crate::model::checkpoint::{LoadedModel, CODES_PATH};
use crate::model::optim::Adam;
use crate::model::samples::{sample_points_mixed, SubjectSamples, CHANNELS};
use crate::model::template::occupancy_label;

#[derive(Clone, Debug)]
pub struct FitOptions {
    pub iterations: usize,
    pub lr: f64,
    pub points: usize,
    /// Nodes per axis of the fitted code grids.
    pub code_res: i64,
    pub seed: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            iterations: 260,
            lr: 0.01,
            points: 32_768,
            code_res: 4,
            seed: 0,
        }
    }
}

impl FitOptions {
    /// Every option in its range, before anything is read or allocated:
    /// at most a million iterations (the loss of each is kept), 2^22
    /// points per iteration, and code grids of the network's largest
    /// latent resolution (64).
    pub fn check(&self) -> Result<()> {
        let ok = (1..=1_000_000).contains(&self.iterations)
            && (4..=1 << 22).contains(&self.points)
            && (2..=64).contains(&self.code_res)
            && self.lr.is_finite()
            && self.lr > 0.0;
        if !ok {
            return Err(Error::Invalid(format!(
                "fit: iterations must be 1 to 1000000, points 4 to 4194304, code resolution 2 to 64 \
                 and lr finite and positive (got {}, {}, {}, {})",
                self.iterations, self.points, self.code_res, self.lr
            )));
        }
        Ok(())
    }
}

/// Fitted codes and the loss of every iteration.
pub struct FitResult {
    /// `[1, C, R, R, R]`.
    pub z_s: Tensor,
    pub z_ds: Tensor,
    pub losses: Vec<f64>,
    pub learning_rates: Vec<f64>,
}

/// PyTorch's `ReduceLROnPlateau(mode='min', factor, patience,
/// threshold=1e-4, threshold_mode='rel', cooldown=0, min_lr=0)`.
#[derive(Clone, Debug)]
pub struct ReduceOnPlateau {
    pub lr: f64,
    factor: f64,
    patience: usize,
    best: f64,
    bad: usize,
}

impl ReduceOnPlateau {
    pub fn new(lr: f64, factor: f64, patience: usize) -> ReduceOnPlateau {
        ReduceOnPlateau {
            lr,
            factor,
            patience,
            best: f64::INFINITY,
            bad: 0,
        }
    }

    /// Records a loss; returns the learning rate for the next step.
    pub fn step(&mut self, loss: f64) -> f64 {
        if loss < self.best * (1.0 - 1e-4) {
            self.best = loss;
            self.bad = 0;
        } else {
            self.bad += 1;
            if self.bad > self.patience {
                self.lr *= self.factor;
                self.bad = 0;
            }
        }
        self.lr
    }
}

/// The fitting loss (see the module docs) and its value.
fn fit_loss(
    model: &LoadedModel,
    p: &Tensor,
    occ: &Tensor,
    diag: &Tensor,
    z_s: &Tensor,
    z_ds: &Tensor,
) -> Tensor {
    let (s0, s1) = model.model.forward(p, diag, z_s, z_ds);
    let mse0 = (&s0 - occ).square().mean(Kind::Float);
    let weighted = ((&s1 - occ).square() * (occ + 1.0)).mean(Kind::Float);
    let reg = (z_s.square().mean(Kind::Float) + z_ds.square().mean(Kind::Float)) * 0.5;
    mse0 + weighted * 3.0 + reg * 1e-4
}

/// Fits the codes of one subject (see the module docs).
pub fn fit(
    model: &LoadedModel,
    samples: &SubjectSamples,
    diagnosis: &Diagnosis,
    opts: &FitOptions,
) -> Result<FitResult> {
    fit_with_progress(model, samples, diagnosis, opts, &|_| {})
}

/// What a fit reports as it goes.
pub enum FitProgress<'a> {
    /// A stage starts (resampling, distance fields, reconstruction).
    Stage(&'a str),
    /// An iteration is done: its index and loss.
    Iteration(usize, f64),
}

/// [`fit`] that calls `progress` after every iteration.
pub fn fit_with_progress(
    model: &LoadedModel,
    samples: &SubjectSamples,
    diagnosis: &Diagnosis,
    opts: &FitOptions,
    progress: &dyn Fn(FitProgress),
) -> Result<FitResult> {
    if samples.is_empty() {
        return Err(Error::Invalid("cannot fit an empty label map".into()));
    }
    opts.check()?;
    // Freeze the network: gradients reach the codes only.
    for (_, t) in model.vs.variables() {
        let _ = t.set_requires_grad(false);
    }
    let r = opts.code_res;
    let c = model.config.network.z_s_dim;
    let mut rng: ChaCha8Rng = step_rng(opts.seed, "fit-codes", 0, 0);
    let mut init = || {
        let v: Vec<f32> = (0..(c * r * r * r) as usize)
            .map(|_| {
                (<StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng) * 0.01)
                    as f32
            })
            .collect();
        Tensor::from_slice(&v)
            .view([1, c, r, r, r])
            .set_requires_grad(true)
    };
    let z_s = init();
    let z_ds = init();
    let mut adam = Adam::new([
        (format!("{CODES_PATH}.z_s"), z_s.shallow_clone()),
        (format!("{CODES_PATH}.z_ds"), z_ds.shallow_clone()),
    ]);
    let diag = Tensor::from_slice(&diagnosis.vector()).view([1, Defect::COUNT as i64]);
    let mut plateau = ReduceOnPlateau::new(opts.lr, 0.6, 15);
    let mut lr = opts.lr;
    let mut losses = Vec::with_capacity(opts.iterations);
    let mut lrs = Vec::with_capacity(opts.iterations);
    for it in 0..opts.iterations {
        // Sampled as the model was trained (its uniform share included).
        let uniform = model.config.train.uniform_points(opts.points);
        let (pts, occ) = sample_points_mixed(
            samples,
            &model.config.mapping,
            opts.points,
            uniform,
            &mut step_rng(opts.seed, "fit-points", it, 0),
        );
        let n = pts.len() as i64;
        let p = Tensor::from_slice(&pts.concat()).view([1, n, 3]);
        let o = Tensor::from_slice(&occ.concat()).view([1, n, CHANNELS as i64]);
        let loss = fit_loss(model, &p, &o, &diag, &z_s, &z_ds);
        let value = loss.double_value(&[]);
        if !value.is_finite() {
            return Err(Error::Invalid(format!(
                "fitting diverged at iteration {it}: loss {value}"
            )));
        }
        adam.zero_grad();
        loss.backward();
        adam.step([false, false, true], lr);
        losses.push(value);
        lrs.push(lr);
        lr = plateau.step(value);
        progress(FitProgress::Iteration(it, value));
    }
    Ok(FitResult {
        z_s: z_s.detach(),
        z_ds: z_ds.detach(),
        losses,
        learning_rates: lrs,
    })
}

/// The reconstruction's occupancies at mm points, one forward pass for
/// both: `(act(s0), act(s1))` per point (without and with the correction).
pub fn occupancy_pair_at(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    z_s: &Tensor,
    z_ds: &Tensor,
    points_mm: &[[f64; 3]],
) -> Vec<([f32; CHANNELS], [f32; CHANNELS])> {
    const BATCH: usize = 32_768;
    let diag = Tensor::from_slice(&diagnosis.vector()).view([1, Defect::COUNT as i64]);
    let rows = |t: Tensor, n: usize| -> Vec<[f32; CHANNELS]> {
        let t = t.to_kind(Kind::Float).contiguous().view([-1]);
        let mut v = vec![0f32; n * CHANNELS];
        t.copy_data(&mut v, n * CHANNELS);
        v.chunks_exact(CHANNELS)
            .map(|r| <[f32; CHANNELS]>::try_from(r).expect("7 channels"))
            .collect()
    };
    let mut out = Vec::with_capacity(points_mm.len());
    tch::no_grad(|| {
        for chunk in points_mm.chunks(BATCH) {
            let flat: Vec<f32> = chunk
                .iter()
                .flat_map(|q| model.config.mapping.to_cube(*q).map(|x| x as f32))
                .collect();
            let p = Tensor::from_slice(&flat).view([1, chunk.len() as i64, 3]);
            let (s0, s1) = model.model.forward(&p, &diag, z_s, z_ds);
            out.extend(rows(s0, chunk.len()).into_iter().zip(rows(s1, chunk.len())));
        }
    });
    out
}

/// Both reconstructions as label maps on a grid (`dims`, voxel -> mm
/// `affine`): the occupancy label ([`occupancy_label`]) at every voxel
/// centre, `(without correction, with correction)`.
pub fn reconstruct_label_maps(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    z_s: &Tensor,
    z_ds: &Tensor,
    dims: [usize; 3],
    affine: nalgebra::Matrix4<f64>,
) -> (LabelMap, LabelMap) {
    reconstruct_where(model, diagnosis, z_s, z_ds, (dims, affine), |_| true)
}

/// [`reconstruct_label_maps`] that runs the network only at the voxel
/// centres `keep` accepts; the others are background.
fn reconstruct_where(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    z_s: &Tensor,
    z_ds: &Tensor,
    (dims, affine): ([usize; 3], nalgebra::Matrix4<f64>),
    keep: impl Fn(&[f64; 3]) -> bool,
) -> (LabelMap, LabelMap) {
    let mut s0 = LabelMap::new(dims, affine);
    let mut s1 = LabelMap::new(dims, affine);
    let (voxels, points): (Vec<usize>, Vec<[f64; 3]>) = (0..s0.data.len())
        .filter_map(|v| {
            let p = s0.world([
                (v % dims[0]) as f64,
                ((v / dims[0]) % dims[1]) as f64,
                (v / (dims[0] * dims[1])) as f64,
            ]);
            keep(&p).then_some((v, p))
        })
        .unzip();
    let pairs = occupancy_pair_at(model, diagnosis, z_s, z_ds, &points);
    for (v, (r0, r1)) in voxels.into_iter().zip(pairs) {
        s0.data[v] = occupancy_label(&r0);
        s1.data[v] = occupancy_label(&r1);
    }
    (s0, s1)
}

/// Writes fitted codes (`z_s`, `z_ds`) as safetensors, atomically.
pub fn save_codes(path: &std::path::Path, z_s: &Tensor, z_ds: &Tensor) -> Result<()> {
    let tmp = path.with_extension("safetensors.tmp");
    Tensor::write_safetensors(&[("z_s", z_s), ("z_ds", z_ds)], &tmp)
        .map_err(|e| Error::format(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Reads codes written by [`save_codes`]: `(z_s, z_ds)`, each `[1, C, R, R, R]`.
pub fn load_codes(path: &std::path::Path, channels: i64) -> Result<(Tensor, Tensor)> {
    let list = Tensor::read_safetensors(path).map_err(|e| {
        Error::format(
            path,
            crate::model::checkpoint::readable_tch_error(&e.to_string()),
        )
    })?;
    let get = |name: &str| -> Result<Tensor> {
        let t = list
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, t)| t.shallow_clone())
            .ok_or_else(|| {
                Error::format(
                    path,
                    format!("no '{name}' tensor (not a code file written by chdmesh fit?)"),
                )
            })?;
        let s = t.size();
        if s.len() != 5
            || s[0] != 1
            || s[1] != channels
            || s[2] < 2
            || s[2] != s[3]
            || s[3] != s[4]
            || t.kind() != Kind::Float
        {
            return Err(Error::format(
                path,
                format!(
                    "'{name}' has shape {s:?} ({:?}); expected [1, {channels}, R, R, R] float",
                    t.kind()
                ),
            ));
        }
        Ok(t)
    };
    Ok((get("z_s")?, get("z_ds")?))
}

/// Voxels per axis of the model's cube that a fitted map is resampled to
/// at most: the training cohort's grid (128^3 phantoms over the cube).
pub const FITTING_GRID_VOXELS: f64 = 128.0;

/// The finest spacing (mm) a map is fitted at: finer maps (a 0.49 mm CT)
/// are resampled to it first, so the distance fields and the
/// reconstruction cost what a training subject costs.
pub fn fitting_spacing_mm(mapping: &crate::base::anatomy::CubeMapping) -> f64 {
    2.0 * mapping.half_extent_mm / FITTING_GRID_VOXELS
}

/// What [`fit_to_folder`] writes, in order.
pub const FOLDER_FILES: [&str; 5] = [
    "codes.safetensors",
    "fit_log.csv",
    "reconstruction.nii.gz",
    "reconstruction_s0.nii.gz",
    PLACEMENT_FILE,
];

/// The fit folder's record of how the map was placed in the model's cube.
pub const PLACEMENT_FILE: &str = "placement.json";

/// `chdmesh fit`: fits the codes of `map` (all seven structures needed)
/// and writes [`FOLDER_FILES`] into `out`: the codes, the per-iteration
/// log, the reconstructions with and without correction (ImageCHD labels)
/// on the map's own grid, and the placement that takes the map's world
/// frame to the model's.
///
/// The map is placed first (scaled, for [`Placement::Similarity`], then
/// moved onto the cube), then resampled to [`fitting_spacing_mm`] if it is
/// finer: so the same anatomy at any size and position is fitted on the
/// same grid. The reconstructions are decoded on that grid, where the
/// model's cube holds them (outside it they are background), and taken
/// back to the map's grid by nearest neighbour. `progress` hears of each
/// stage and iteration.
pub fn fit_to_folder(
    model: &LoadedModel,
    map: &LabelMap,
    diagnosis: &Diagnosis,
    opts: &FitOptions,
    placement: Placement,
    out: &std::path::Path,
    progress: &dyn Fn(FitProgress),
) -> Result<FolderFit> {
    use crate::base::anatomy::Structure;
    if let Some(s) = Structure::ALL.iter().find(|s| map.count(**s) == 0) {
        return Err(Error::Invalid(format!(
            "structure {} ({}) is empty: fitting needs all seven structures",
            s.name(),
            s.long_name()
        )));
    }
    let scale = match placement {
        Placement::Translate => 1.0,
        Placement::Similarity => {
            progress(FitProgress::Stage("sizing to the type template"));
            size_to_template(model, map, diagnosis)?
        }
    };
    // One copy of the map: scaled, resampled if finer, then moved in place.
    let scaled = scaled(map, scale);
    let spacing = fitting_spacing_mm(&model.config.mapping);
    let mut centred = if scaled.spacing().iter().any(|&h| h < spacing - 1e-9) {
        progress(FitProgress::Stage("resampling to the model's grid"));
        crate::labelmap::resample::resample_isotropic(&scaled, spacing)
    } else {
        scaled
    };
    let shift = cube_shift(&centred, &model.config.mapping);
    shift_affine(&mut centred, shift);
    let record = PlacementRecord {
        placement,
        scale,
        translation_mm: shift,
        map_dims: map.dims,
        map_affine: std::array::from_fn(|r| std::array::from_fn(|c| map.affine[(r, c)])),
    };
    progress(FitProgress::Stage("signed distance fields"));
    let samples = crate::model::samples::prepare(&centred);
    let r = fit_with_progress(model, &samples, diagnosis, opts, progress)?;
    progress(FitProgress::Stage("reconstruction"));
    write_fit_folder(model, diagnosis, &r, &centred, map, &record, out)?;
    Ok(FolderFit {
        result: r,
        placement: record,
    })
}

/// How a map is placed in the model's cube before its codes are fitted.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// Moved so that its heart's bounding box is centred on the cube.
    Translate,
    /// Also scaled about the world origin so that its heart has the volume
    /// of the model's type template: hearts come in many sizes (a
    /// neonate's to an adult's), the codes model their shape.
    #[default]
    Similarity,
}

/// The similarity that took a fitted map's world frame (mm) to the
/// model's: `p_model = scale * p_map + translation_mm`. Written as
/// [`PLACEMENT_FILE`] beside the codes, so that what is made from them can
/// be taken back to the patient's frame ([`PlacementRecord::to_map`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementRecord {
    pub placement: Placement,
    pub scale: f64,
    pub translation_mm: [f64; 3],
    /// The fitted map's grid: what is made from the codes can be written
    /// back on it.
    pub map_dims: [usize; 3],
    /// Its voxel-to-world affine (mm), rows.
    pub map_affine: [[f64; 4]; 4],
}

impl PlacementRecord {
    /// The [`PLACEMENT_FILE`] of a fit folder, checked: a positive finite
    /// scale within [`SIZE_FACTOR_RANGE`], a finite translation and an
    /// invertible affine.
    pub fn read(path: &std::path::Path) -> Result<PlacementRecord> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let r: PlacementRecord = serde_json::from_slice(&bytes)
            .map_err(|e| Error::format(path, format!("not a placement record: {e}")))?;
        let (lo, hi) = SIZE_FACTOR_RANGE;
        let affine = r.map_affine_matrix();
        let bad = if !(lo..=hi).contains(&r.scale) {
            Some(format!("scale {} outside x{lo} to x{hi}", r.scale))
        } else if r.translation_mm.iter().any(|t| !t.is_finite()) {
            Some(format!("translation {:?} not finite", r.translation_mm))
        } else if affine.iter().any(|x| !x.is_finite()) || affine.try_inverse().is_none() {
            Some("the map's affine is not invertible".into())
        } else {
            None
        };
        match bad {
            Some(why) => Err(Error::format(path, why)),
            None => Ok(r),
        }
    }

    /// [`Self::map_affine`] as a matrix.
    pub fn map_affine_matrix(&self) -> nalgebra::Matrix4<f64> {
        nalgebra::Matrix4::from_fn(|r, c| self.map_affine[r][c])
    }

    /// A point of the map's frame in the model's.
    pub fn to_model(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.scale * p[a] + self.translation_mm[a])
    }
    /// A point of the model's frame in the map's.
    pub fn to_map(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| (p[a] - self.translation_mm[a]) / self.scale)
    }
    /// A voxel-to-world affine of the model's frame in the map's.
    fn affine_to_map(&self, affine: &nalgebra::Matrix4<f64>) -> nalgebra::Matrix4<f64> {
        let mut out = *affine;
        for r in 0..3 {
            out[(r, 3)] -= self.translation_mm[r];
            for c in 0..4 {
                out[(r, c)] /= self.scale;
            }
        }
        out
    }
}

/// What [`fit_to_folder`] found: the fit, and how the map was placed.
pub struct FolderFit {
    pub result: FitResult,
    pub placement: PlacementRecord,
}

/// The scales [`Placement::Similarity`] may apply: from 1/5 (a heart five
/// times the type template's size, beyond any adult's dilated one) to 5
/// (a fifth of its size, below a neonate's: a neonate's heart is about a
/// quarter of an adult's in each dimension). A map needing more is
/// refused, as its voxel spacing is most likely wrong.
pub const SIZE_FACTOR_RANGE: (f64, f64) = (0.2, 5.0);

/// The factor that gives `map`'s heart (all structures) the volume of the
/// type template of `diagnosis` (decoded on a 64^3 grid over the cube),
/// an error outside [`SIZE_FACTOR_RANGE`]. The template is a fixed
/// reference per type, so the same anatomy at any size is fitted alike;
/// it lives in the flow's type space, so the factor is not 1 for a heart
/// of the training size (1.106 for the real CT heart under
/// `models/default-model`).
fn size_to_template(model: &LoadedModel, map: &LabelMap, diagnosis: &Diagnosis) -> Result<f64> {
    let template = crate::model::template::type_template_label_map(
        &model.model,
        &model.config.mapping,
        diagnosis,
        64,
    );
    let volume =
        |m: &LabelMap| m.data.iter().filter(|&&l| l != 0).count() as f64 * m.voxel_volume();
    let (want, have) = (volume(&template), volume(map));
    if want <= 0.0 {
        return Err(Error::Invalid(format!(
            "the model's {diagnosis} template is empty: nothing to size the map to"
        )));
    }
    let factor = (want / have).cbrt();
    let (lo, hi) = SIZE_FACTOR_RANGE;
    if !(lo..=hi).contains(&factor) {
        return Err(Error::ScaleOutOfReach {
            have_ml: have / 1000.0,
            want_ml: want / 1000.0,
            needed: factor,
            range: SIZE_FACTOR_RANGE,
            diagnosis: diagnosis.to_string(),
        });
    }
    Ok(factor)
}

/// `map` with its world coordinates scaled by `factor` (about the origin;
/// [`cube_shift`] then places it).
fn scaled(map: &LabelMap, factor: f64) -> LabelMap {
    let mut out = map.clone();
    for r in 0..3 {
        for c in 0..4 {
            out.affine[(r, c)] *= factor;
        }
    }
    out
}

/// The translation (mm) that centres `map`'s foreground box on the model's
/// cube: a scanner's coordinates put a real heart anywhere (the real CT's
/// lies 95 mm below the shipped cube's centre, wholly outside it), and the
/// model knows its cube only. Zero for an empty map.
fn cube_shift(map: &LabelMap, mapping: &crate::base::anatomy::CubeMapping) -> [f64; 3] {
    match crate::labelmap::dataset::foreground_box(map) {
        Some((lo, hi)) => std::array::from_fn(|a| mapping.center_mm[a] - 0.5 * (lo[a] + hi[a])),
        None => [0.0; 3],
    }
}

fn shift_affine(map: &mut LabelMap, shift: [f64; 3]) {
    for (a, d) in shift.iter().enumerate() {
        map.affine[(a, 3)] += d;
    }
}

/// `map` moved (its affine translated) so that its foreground box is
/// centred on the model's cube (see [`cube_shift`]).
pub fn centred_on_cube(map: &LabelMap, mapping: &crate::base::anatomy::CubeMapping) -> LabelMap {
    let mut centred = map.clone();
    shift_affine(&mut centred, cube_shift(map, mapping));
    centred
}

/// The files of [`fit_to_folder`]: codes, log, placement, and the
/// reconstructions, decoded on the centred grid and written on `map`'s own.
fn write_fit_folder(
    model: &LoadedModel,
    diagnosis: &Diagnosis,
    r: &FitResult,
    centred: &LabelMap,
    map: &LabelMap,
    placement: &PlacementRecord,
    out: &std::path::Path,
) -> Result<()> {
    use crate::base::anatomy::LabelConvention;
    use crate::labelmap::nifti;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    save_codes(&out.join(FOLDER_FILES[0]), &r.z_s, &r.z_ds)?;
    let mut log = String::from("iteration,lr,loss\n");
    for (i, (l, lr)) in r.losses.iter().zip(&r.learning_rates).enumerate() {
        log.push_str(&format!("{i},{lr:e},{l:e}\n"));
    }
    crate::base::fsutil::write_atomic(&out.join(FOLDER_FILES[1]), log.as_bytes())?;
    // The model knows its cube only; outside it the map is background.
    let mapping = model.config.mapping;
    let in_cube = |p: &[f64; 3]| mapping.to_cube(*p).iter().all(|c| c.abs() <= 1.0);
    let grid = (centred.dims, centred.affine);
    let (s0, s1) = reconstruct_where(model, diagnosis, &r.z_s, &r.z_ds, grid, in_cube);
    let on_map = |mut s: LabelMap| {
        s.affine = placement.affine_to_map(&s.affine);
        let same_grid = s.dims == map.dims && (s.affine - map.affine).abs().max() < 1e-9;
        if same_grid {
            s.affine = map.affine;
            s
        } else {
            crate::labelmap::resample::resample_to_grid(&s, map.dims, map.affine)
        }
    };
    nifti::write_label_map(
        &out.join(FOLDER_FILES[2]),
        &on_map(s1),
        LabelConvention::ImageChd,
    )?;
    nifti::write_label_map(
        &out.join(FOLDER_FILES[3]),
        &on_map(s0),
        LabelConvention::ImageChd,
    )?;
    let json = serde_json::to_string_pretty(placement)? + "\n";
    crate::base::fsutil::write_atomic(&out.join(FOLDER_FILES[4]), json.as_bytes())
}
