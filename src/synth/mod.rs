//! Synthetic images for label maps (`chdmesh synth-image`): image-
//! segmentation pairs for training segmentation networks on rare CHD types.
//!
//! No CT images can be had here to train the paper's conditional GAN, so
//! images come from a knowledge-based appearance model instead, the way
//! SynthSeg (Billot et al., Med Image Anal 86, 2023) makes brain MRI:
//! 1. every voxel gets a tissue ([`tissue::Tissue`]): the map's seven
//!    structures, and a body around them ([`thorax`]);
//! 2. each tissue gets a mean drawn in its range and a smooth texture;
//! 3. the scanner: a Gaussian point-spread function (FWHM per axis), the
//!    slice profile (a box of the slice thickness along the world's
//!    superior axis), then correlated noise (white noise blurred and scaled
//!    to the stated standard deviation);
//! 4. values are rounded to int16.
//!
//! Two modes ([`ImageMode`]):
//! - `ct`: contrast-enhanced cardiac CT in Hounsfield units, with the
//!   tissue ranges and their sources in [`tissue`];
//! - `random`: domain randomisation: every tissue's mean and texture,
//!   the blur, slice thickness and axis, noise, a smooth multiplicative bias
//!   field and a gamma drawn at random (arbitrary units 0..1000), so that
//!   a network trained on them learns shape, not one scanner's contrast.
//!
//! The image has the label map's grid and affine. Everything random comes
//! from [`crate::base::rng::hashed`] with the seed and the case name, so the same
//! map, options, seed and case give the same bytes.

pub mod check;
pub mod filter;
pub mod nnunet;
pub mod thorax;
pub mod tissue;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::base::error::{Error, Result};
use crate::labelmap::LabelMap;
use tissue::{ContrastPhase, Tissue};

/// The largest grid an image is made for: about 24 bytes of working memory
/// per voxel, so 6 GiB at this size.
pub const MAX_VOXELS: usize = 1 << 28;
/// Hounsfield range stored: what 12-bit CT holds.
pub const HU_RANGE: (f32, f32) = (-1024.0, 3071.0);
/// Range of the random mode's arbitrary units.
pub const RANDOM_RANGE: (f32, f32) = (0.0, 1000.0);
/// FWHM of a Gaussian over its standard deviation.
const FWHM_PER_SIGMA: f64 = 2.354_820_045;

/// Which appearance model makes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageMode {
    /// Contrast-enhanced cardiac CT, in HU.
    #[default]
    Ct,
    /// Domain randomisation (arbitrary units).
    Random,
}

impl ImageMode {
    pub fn name(self) -> &'static str {
        match self {
            ImageMode::Ct => "ct",
            ImageMode::Random => "random",
        }
    }
}

impl std::str::FromStr for ImageMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "ct" => Ok(ImageMode::Ct),
            "random" => Ok(ImageMode::Random),
            _ => Err(format!("unknown image mode '{s}' (expected ct or random)")),
        }
    }
}

impl std::fmt::Display for ImageMode {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How an image is made. The scanner settings apply to `ct`; `random`
/// draws its own.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SynthOptions {
    pub mode: ImageMode,
    pub seed: u64,
    pub phase: ContrastPhase,
    /// FWHM of the scanner's point-spread function (mm, every axis).
    pub psf_fwhm_mm: f64,
    /// Reconstructed slice thickness along the superior axis (mm); `None`:
    /// the grid's spacing there (no extra blur).
    pub slice_mm: Option<f64>,
    /// Standard deviation of the scanner noise (HU).
    pub noise_hu: f64,
    /// Correlation length of the noise (mm, the Gaussian's sigma).
    pub noise_corr_mm: f64,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            mode: ImageMode::Ct,
            seed: 0,
            phase: ContrastPhase::default(),
            psf_fwhm_mm: 1.0,
            slice_mm: None,
            noise_hu: 25.0,
            noise_corr_mm: 0.6,
        }
    }
}

impl SynthOptions {
    /// Every option in range (one place for the checks).
    pub fn check(&self) -> Result<()> {
        let bad = |what: &str, v: f64, range: &str| {
            Err(Error::Invalid(format!("{what} must be {range} (got {v})")))
        };
        let finite_in = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        if !finite_in(self.psf_fwhm_mm, 0.0, 20.0) {
            return bad("the PSF FWHM (mm)", self.psf_fwhm_mm, "between 0 and 20");
        }
        if let Some(s) = self.slice_mm.filter(|&s| !finite_in(s, 0.0, 20.0)) {
            return bad("the slice thickness (mm)", s, "between 0 and 20");
        }
        if !finite_in(self.noise_hu, 0.0, 500.0) {
            return bad("the noise (HU)", self.noise_hu, "between 0 and 500");
        }
        if !finite_in(self.noise_corr_mm, 0.0, 10.0) {
            return bad(
                "the noise correlation (mm)",
                self.noise_corr_mm,
                "between 0 and 10",
            );
        }
        Ok(())
    }
}

/// What one tissue got in an image.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct TissueDraw {
    pub tissue: String,
    pub mean: f64,
    pub texture_sd: f64,
}

/// Everything drawn for one image: enough to explain it (and to test it).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Appearance {
    pub mode: ImageMode,
    pub seed: u64,
    pub case: String,
    /// `ct` only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phase: Option<ContrastPhase>,
    pub units: String,
    pub psf_fwhm_mm: [f64; 3],
    /// Index axis of the slices (the one nearest the world's superior axis)
    /// and their thickness (mm).
    pub slice_axis: usize,
    pub slice_mm: f64,
    pub noise_sd: f64,
    pub noise_corr_mm: f64,
    /// Standard deviation of the log of the multiplicative bias field (`random`).
    pub bias_sd: f64,
    /// Exponent applied to the normalised intensities (`random`; 1 for `ct`).
    pub gamma: f64,
    pub tissues: Vec<TissueDraw>,
}

impl Appearance {
    /// The drawn mean of `t`.
    pub fn mean_of(&self, t: Tissue) -> f64 {
        self.tissues[t.code() as usize].mean
    }
}

/// An int16 image on a label map's grid.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthImage {
    pub dims: [usize; 3],
    pub affine: nalgebra::Matrix4<f64>,
    pub data: Vec<i16>,
    pub appearance: Appearance,
}

impl SynthImage {
    /// Writes the image as NIfTI (gzip by the `.gz` name), atomically.
    pub fn write(&self, path: &std::path::Path) -> Result<()> {
        let descrip = format!(
            "chdmesh synth-image {} seed {}",
            self.appearance.mode, self.appearance.seed
        );
        crate::labelmap::nifti::write_i16_image(path, self.dims, &self.affine, &self.data, &descrip)
    }
}

/// The stream of one image: its seed and its case name.
fn image_rng(opts: &SynthOptions, case: &str) -> ChaCha8Rng {
    crate::base::rng::hashed(b"chdmesh-image", opts.seed, case, &[opts.mode as u64])
}

/// Checks that `map` can get an image: 3-D, not too large, a heart in it.
fn check_map(map: &LabelMap) -> Result<()> {
    if let Some(a) = (0..3).find(|&a| map.dims[a] < 2) {
        return Err(Error::Invalid(format!(
            "a synthetic image needs a 3-D label map, but axis {a} of the grid {:?} has a single voxel (a 2-D map)",
            map.dims
        )));
    }
    let n: usize = map.dims.iter().product();
    if n > MAX_VOXELS {
        return Err(Error::Invalid(format!(
            "the grid {:?} has {n} voxels; a synthetic image needs about {} GiB for it (at most {MAX_VOXELS} voxels: resample the map coarser with `chdmesh resample`)",
            map.dims,
            (n * 24) >> 30
        )));
    }
    if map.data.iter().any(|&l| l > 7) {
        return Err(Error::Invalid("the map holds labels outside 0..7".into()));
    }
    if map.data.iter().all(|&l| l == 0) {
        return Err(Error::Invalid(
            "the label map has no foreground: there is no heart to make an image of".into(),
        ));
    }
    Ok(())
}

/// The index axis nearest the world's superior (z) axis: the slice axis.
fn slice_axis(map: &LabelMap) -> usize {
    (0..3)
        .max_by(|&a, &b| {
            let z = |c: usize| (map.affine[(2, c)] / map.spacing()[c]).abs();
            z(a).total_cmp(&z(b)).then(b.cmp(&a))
        })
        .expect("three axes")
}

/// Makes the image of `map` for case `case` (see the module docs).
pub fn synthesize(map: &LabelMap, opts: &SynthOptions, case: &str) -> Result<SynthImage> {
    opts.check()?;
    check_map(map)?;
    let (codes, _) = thorax::tissue_map(map).expect("checked: a foreground");
    let mut rng = image_rng(opts, case);
    let appearance = match opts.mode {
        ImageMode::Ct => ct_appearance(map, opts, case, &mut rng),
        ImageMode::Random => random_appearance(map, opts, case, &mut rng),
    };
    let data = render(map, &codes, &appearance, &mut rng);
    Ok(SynthImage {
        dims: map.dims,
        affine: map.affine,
        data,
        appearance,
    })
}

fn ct_appearance(
    map: &LabelMap,
    opts: &SynthOptions,
    case: &str,
    rng: &mut ChaCha8Rng,
) -> Appearance {
    let axis = slice_axis(map);
    let tissues = Tissue::all()
        .iter()
        .map(|&t| {
            let r = tissue::ct_appearance(t, opts.phase);
            TissueDraw {
                tissue: t.name().into(),
                mean: rng.gen_range(r.mean.0..=r.mean.1),
                texture_sd: r.texture_sd,
            }
        })
        .collect();
    Appearance {
        mode: ImageMode::Ct,
        seed: opts.seed,
        case: case.to_string(),
        phase: Some(opts.phase),
        units: "HU".into(),
        psf_fwhm_mm: [opts.psf_fwhm_mm; 3],
        slice_axis: axis,
        slice_mm: opts.slice_mm.unwrap_or(map.spacing()[axis]),
        noise_sd: opts.noise_hu,
        noise_corr_mm: opts.noise_corr_mm,
        bias_sd: 0.0,
        gamma: 1.0,
        tissues,
    }
}

/// SynthSeg's ranges, scaled to 0..1000: means uniform over the range,
/// texture up to 5 %, PSF FWHM 0.5-3 mm, slices up to 5 mm along a random
/// axis, noise up to 4 %, bias log-sd up to 0.3, gamma exp(N(0, 0.25)).
fn random_appearance(
    map: &LabelMap,
    opts: &SynthOptions,
    case: &str,
    rng: &mut ChaCha8Rng,
) -> Appearance {
    let tissues = Tissue::all()
        .iter()
        .map(|&t| TissueDraw {
            tissue: t.name().into(),
            mean: rng.gen_range(RANDOM_RANGE.0 as f64..=RANDOM_RANGE.1 as f64),
            texture_sd: rng.gen_range(0.0..=50.0),
        })
        .collect();
    let axis = rng.gen_range(0..3);
    let spacing = map.spacing()[axis];
    let gamma: f64 = (0.25 * rng.sample::<f64, _>(rand_distr::StandardNormal)).exp();
    Appearance {
        mode: ImageMode::Random,
        seed: opts.seed,
        case: case.to_string(),
        phase: None,
        units: "arbitrary".into(),
        psf_fwhm_mm: std::array::from_fn(|_| rng.gen_range(0.5..=3.0)),
        slice_axis: axis,
        slice_mm: rng.gen_range(spacing..=spacing.max(5.0)),
        noise_sd: rng.gen_range(0.0..=40.0),
        noise_corr_mm: rng.gen_range(0.0..=1.0),
        bias_sd: rng.gen_range(0.0..=0.3),
        gamma,
        tissues,
    }
}

/// Image formation from the tissue codes and the drawn appearance.
fn render(map: &LabelMap, codes: &[u8], a: &Appearance, rng: &mut ChaCha8Rng) -> Vec<i16> {
    let dims = map.dims;
    let spacing = map.spacing();
    let per_mm = |mm: f64, axis: usize| mm / spacing[axis];
    // Texture: one smooth field (2 mm), scaled per tissue.
    let texture = filter::smooth_field(dims, std::array::from_fn(|ax| per_mm(2.0, ax)), rng.gen());
    let mean: Vec<f32> = a.tissues.iter().map(|t| t.mean as f32).collect();
    let sd: Vec<f32> = a.tissues.iter().map(|t| t.texture_sd as f32).collect();
    let mut img: Vec<f32> = codes
        .par_iter()
        .zip(&texture)
        .map(|(&c, &x)| mean[c as usize] + sd[c as usize] * x)
        .collect();
    drop(texture);
    // The scanner: PSF on every axis, the slice profile on the slice axis.
    let kernels: [Vec<f32>; 3] = std::array::from_fn(|ax| {
        let psf = filter::gaussian_kernel(per_mm(a.psf_fwhm_mm[ax] / FWHM_PER_SIGMA, ax));
        if ax == a.slice_axis {
            convolve_taps(&psf, &filter::box_kernel(per_mm(a.slice_mm, ax)))
        } else {
            psf
        }
    });
    filter::convolve(&mut img, dims, &kernels);
    if a.bias_sd > 0.0 {
        apply_bias(&mut img, dims, a.bias_sd, rng);
    }
    let noise_seed: u64 = rng.gen();
    if a.noise_sd > 0.0 {
        let corr: [f64; 3] = std::array::from_fn(|ax| per_mm(a.noise_corr_mm, ax));
        let noise = filter::smooth_field(dims, corr, noise_seed);
        let s = a.noise_sd as f32;
        img.par_iter_mut()
            .zip(&noise)
            .for_each(|(v, n)| *v += s * n);
    }
    let range = match a.mode {
        ImageMode::Ct => HU_RANGE,
        ImageMode::Random => {
            apply_gamma(&mut img, a.gamma);
            RANDOM_RANGE
        }
    };
    img.par_iter()
        .map(|&v| v.clamp(range.0, range.1).round() as i16)
        .collect()
}

/// The full convolution of two kernels (odd lengths give an odd length).
fn convolve_taps(a: &[f32], b: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Multiplies by `exp(b)`, `b` trilinear over a 4^3 lattice of N(0, sd)
/// values spanning the grid: a smooth, slowly varying bias field.
fn apply_bias(img: &mut [f32], dims: [usize; 3], sd: f64, rng: &mut ChaCha8Rng) {
    const L: usize = 4;
    let lattice: Vec<f64> = (0..L * L * L)
        .map(|_| sd * rng.sample::<f64, _>(rand_distr::StandardNormal))
        .collect();
    let at = |ijk: [f64; 3]| -> f64 {
        let mut p = [0usize; 3];
        let mut t = [0.0f64; 3];
        for a in 0..3 {
            let u = ijk[a] / (dims[a] - 1).max(1) as f64 * (L - 1) as f64;
            p[a] = (u.floor() as usize).min(L - 2);
            t[a] = u - p[a] as f64;
        }
        let mut v = 0.0;
        for corner in 0..8 {
            let d = [corner & 1, (corner >> 1) & 1, corner >> 2];
            let w: f64 = (0..3)
                .map(|a| if d[a] == 1 { t[a] } else { 1.0 - t[a] })
                .product();
            v += w * lattice[(p[0] + d[0]) + L * ((p[1] + d[1]) + L * (p[2] + d[2]))];
        }
        v
    };
    let [nx, ny, _] = dims;
    img.par_iter_mut().enumerate().for_each(|(v, x)| {
        let ijk = [
            (v % nx) as f64,
            ((v / nx) % ny) as f64,
            (v / (nx * ny)) as f64,
        ];
        *x *= at(ijk).exp() as f32;
    });
}

/// Normalises to 0..1 over the image's own range, raises to `gamma`, and
/// scales back to [`RANDOM_RANGE`].
fn apply_gamma(img: &mut [f32], gamma: f64) {
    let lo = img.par_iter().copied().reduce(|| f32::INFINITY, f32::min);
    let hi = img
        .par_iter()
        .copied()
        .reduce(|| f32::NEG_INFINITY, f32::max);
    let span = (hi - lo).max(1e-6);
    let top = RANDOM_RANGE.1;
    img.par_iter_mut()
        .for_each(|x| *x = top * ((*x - lo) / span).powf(gamma as f32));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn option_checks_name_the_option() {
        let mut o = SynthOptions::default();
        assert!(o.check().is_ok());
        o.noise_hu = f64::NAN;
        assert!(o.check().unwrap_err().to_string().contains("noise"));
        o = SynthOptions {
            slice_mm: Some(-1.0),
            ..SynthOptions::default()
        };
        assert!(o.check().unwrap_err().to_string().contains("slice"));
    }

    #[test]
    fn a_flat_map_and_an_empty_map_are_refused() {
        let flat = LabelMap::isotropic([16, 16, 1], 1.0, [0.0; 3]);
        let e = synthesize(&flat, &SynthOptions::default(), "x").unwrap_err();
        assert!(e.to_string().contains("2-D"), "{e}");
        let empty = LabelMap::isotropic([8, 8, 8], 1.0, [0.0; 3]);
        let e = synthesize(&empty, &SynthOptions::default(), "x").unwrap_err();
        assert!(e.to_string().contains("no foreground"), "{e}");
    }
}
