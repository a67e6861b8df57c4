//! Separable convolution of a scalar field on a voxel grid (x fastest):
//! the Gaussian blur of the paper's mask smoothing before extraction and
//! of the conforming mesher's smooth label channels, and the kernels the
//! synthetic images' scanner model convolves with.

use rayon::prelude::*;

/// Normalised Gaussian taps for `sigma` voxels (radius `ceil(3 sigma)`);
/// `[1]` for a sigma of zero or less.
pub fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    if sigma <= 0.0 {
        return vec![1.0];
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|x| (-(x * x) as f64 / (2.0 * sigma.powi(2))).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter().map(|w| w / sum).collect()
}

/// Convolves `values` along `axis` with the centred `kernel` (odd length),
/// replicating the border. Parallel over rows; the result does not depend
/// on the thread count.
pub fn convolve_axis(values: &mut [f32], dims: [usize; 3], axis: usize, kernel: &[f32]) {
    if kernel.len() <= 1 {
        return;
    }
    let r = (kernel.len() / 2) as isize;
    let strides = [1usize, dims[0], dims[0] * dims[1]];
    let (n, stride) = (dims[axis] as isize, strides[axis]);
    let src = values.to_vec();
    // The tap sum at position `x` of the line along `axis` that starts at `s`.
    let tap = |s: usize, x: isize| -> f32 {
        kernel
            .iter()
            .enumerate()
            .map(|(t, w)| {
                let y = (x + t as isize - r).clamp(0, n - 1) as usize;
                w * src[s + y * stride]
            })
            .sum()
    };
    values
        .par_chunks_mut(dims[0])
        .enumerate()
        .for_each(|(row, out)| {
            let base = row * dims[0];
            for (i, o) in out.iter_mut().enumerate() {
                let v = base + i;
                let x = ((v / stride) % dims[axis]) as isize;
                *o = tap(v - x as usize * stride, x);
            }
        });
}

/// Separable Gaussian blur (sigma in voxels per axis), replicating the border.
pub fn gaussian_blur(values: &mut [f32], dims: [usize; 3], sigma: [f64; 3]) {
    for (axis, &s) in sigma.iter().enumerate() {
        if s > 0.0 {
            convolve_axis(values, dims, axis, &gaussian_kernel(s));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blur as it was written before it shared `convolve_axis` (line
    /// by line): the same taps, the same sums, so the same bits.
    fn line_blur(values: &mut [f32], dims: [usize; 3], sigma: [f64; 3]) {
        let strides = [1, dims[0], dims[0] * dims[1]];
        for axis in 0..3 {
            if sigma[axis] <= 0.0 {
                continue;
            }
            let kernel = gaussian_kernel(sigma[axis]);
            let radius = (kernel.len() / 2) as isize;
            let n = dims[axis] as isize;
            let stride = strides[axis];
            let src = values.to_vec();
            for s in (0..values.len()).filter(|&v| (v / stride).is_multiple_of(dims[axis])) {
                for x in 0..n {
                    values[s + x as usize * stride] = kernel
                        .iter()
                        .enumerate()
                        .map(|(t, w)| {
                            w * src[s + (x + t as isize - radius).clamp(0, n - 1) as usize * stride]
                        })
                        .sum();
                }
            }
        }
    }

    #[test]
    fn blur_is_bit_identical_to_the_line_by_line_blur() {
        let dims = [13, 9, 7];
        let field: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|i| ((i * 7919) % 101) as f32 / 10.0)
            .collect();
        for sigma in [[1.0, 0.5, 2.0], [0.0, 1.7, 0.3]] {
            let (mut a, mut b) = (field.clone(), field.clone());
            gaussian_blur(&mut a, dims, sigma);
            line_blur(&mut b, dims, sigma);
            assert_eq!(a, b, "{sigma:?}");
        }
    }
}
