//! The scanner's side of image formation: a separable convolution along
//! each axis (the point-spread function and the slice profile), smooth
//! random fields (texture, correlated noise, bias) and their exact scaling.

pub use crate::labelmap::blur::{convolve_axis, gaussian_kernel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

/// Taps of a slice profile: a box `width` voxels wide (centred), integrated
/// over each voxel's cell, so that width 1 or less is the identity.
pub fn box_kernel(width: f64) -> Vec<f32> {
    if width <= 1.0 {
        return vec![1.0];
    }
    let half = width / 2.0;
    // The outermost taps whose cell still overlaps the box.
    let r = (half + 0.5).ceil() as i64 - 1;
    let k: Vec<f64> = (-r..=r)
        .map(|t| ((t as f64 + 0.5).min(half) - (t as f64 - 0.5).max(-half)).max(0.0))
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter().map(|w| (w / sum) as f32).collect()
}

/// Separable convolution with one kernel per axis.
pub fn convolve(values: &mut [f32], dims: [usize; 3], kernels: &[Vec<f32>; 3]) {
    for (axis, k) in kernels.iter().enumerate() {
        convolve_axis(values, dims, axis, k);
    }
}

/// Standard deviation of a separable convolution of unit white noise:
/// the square root of the product of each kernel's sum of squares.
pub fn white_noise_gain(kernels: &[Vec<f32>; 3]) -> f64 {
    kernels
        .iter()
        .map(|k| k.iter().map(|&w| (w as f64).powi(2)).sum::<f64>())
        .product::<f64>()
        .sqrt()
}

/// A stationary Gaussian random field of zero mean and unit standard
/// deviation (up to the border), smooth on `sigma` voxels per axis. Each
/// z-slab draws from its own stream of `base`, so the field is the same
/// for every thread count.
pub fn smooth_field(dims: [usize; 3], sigma: [f64; 3], base: u64) -> Vec<f32> {
    let slab = dims[0] * dims[1];
    let mut f = vec![0.0f32; slab * dims[2]];
    f.par_chunks_mut(slab).enumerate().for_each(|(k, out)| {
        let mut rng = ChaCha8Rng::seed_from_u64(base);
        rng.set_stream(k as u64 + 1);
        out.iter_mut()
            .for_each(|x| *x = rng.sample::<f32, _>(StandardNormal));
    });
    let kernels = sigma.map(gaussian_kernel);
    convolve(&mut f, dims, &kernels);
    let gain = white_noise_gain(&kernels) as f32;
    f.par_iter_mut().for_each(|x| *x /= gain);
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_of_one_voxel_is_the_identity_and_wider_boxes_sum_to_one() {
        assert_eq!(box_kernel(1.0), vec![1.0]);
        let k = box_kernel(2.0);
        assert_eq!(k.len(), 3);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((k[0] - 0.25).abs() < 1e-6 && (k[1] - 0.5).abs() < 1e-6);
        assert_eq!(box_kernel(3.0), vec![1.0 / 3.0; 3]);
    }

    #[test]
    fn convolution_keeps_a_constant_and_blurs_a_step_symmetrically() {
        let dims = [9, 4, 3];
        let mut v: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|i| {
                if i % 9 < 4 {
                    0.0
                } else if i % 9 == 4 {
                    0.5
                } else {
                    1.0
                }
            })
            .collect();
        let k = gaussian_kernel(1.0);
        convolve_axis(&mut v, dims, 0, &k);
        assert!((v[4] - 0.5).abs() < 1e-5, "{}", v[4]);
        assert!((v[3] + v[5] - 1.0).abs() < 1e-5);
        let mut c = vec![2.0f32; 9 * 4 * 3];
        convolve(&mut c, dims, &[k.clone(), k.clone(), k]);
        assert!(c.iter().all(|x| (x - 2.0).abs() < 1e-5));
    }

    #[test]
    fn smooth_field_has_unit_deviation_and_is_reproducible() {
        let dims = [40, 40, 40];
        let f = smooth_field(dims, [1.5; 3], 7);
        // Away from the border, where the replicated edge correlates the taps.
        let inner: Vec<f64> = (0..f.len())
            .filter(|&v| {
                [v % 40, (v / 40) % 40, v / 1600]
                    .iter()
                    .all(|&c| (5..35).contains(&c))
            })
            .map(|v| f[v] as f64)
            .collect();
        let n = inner.len() as f64;
        let mean = inner.iter().sum::<f64>() / n;
        let sd = (inner.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(
            mean.abs() < 0.1 && (sd - 1.0).abs() < 0.15,
            "mean {mean} sd {sd}"
        );
        assert_eq!(f, smooth_field(dims, [1.5; 3], 7));
        assert_ne!(f, smooth_field(dims, [1.5; 3], 8));
    }
}
