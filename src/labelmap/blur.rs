//! Separable Gaussian blur of a scalar field on a voxel grid (x fastest):
//! the paper's mask smoothing before extraction, and the smooth label
//! channels of the conforming mesher.

use rayon::prelude::*;

/// Separable Gaussian blur (sigma in voxels per axis), replicating the border.
pub fn gaussian_blur(values: &mut [f32], dims: [usize; 3], sigma: [f64; 3]) {
    let strides = [1, dims[0], dims[0] * dims[1]];
    for axis in 0..3 {
        if sigma[axis] <= 0.0 {
            continue;
        }
        let radius = (3.0 * sigma[axis]).ceil() as isize;
        let kernel: Vec<f32> = (-radius..=radius)
            .map(|x| (-(x * x) as f64 / (2.0 * sigma[axis].powi(2))).exp() as f32)
            .collect();
        let sum: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|w| w / sum).collect();
        let n = dims[axis] as isize;
        let stride = strides[axis];
        // Every line along `axis` starts at an index whose `axis` coordinate is 0.
        let starts: Vec<usize> = (0..values.len())
            .filter(|&v| (v / stride).is_multiple_of(dims[axis]))
            .collect();
        let src = values.to_vec();
        let lines: Vec<(usize, Vec<f32>)> = starts
            .par_iter()
            .map(|&s| {
                let line: Vec<f32> = (0..n)
                    .map(|x| {
                        kernel
                            .iter()
                            .enumerate()
                            .map(|(t, w)| {
                                let y = (x + t as isize - radius).clamp(0, n - 1) as usize;
                                w * src[s + y * stride]
                            })
                            .sum()
                    })
                    .collect();
                (s, line)
            })
            .collect();
        for (s, line) in lines {
            for (x, v) in line.into_iter().enumerate() {
                values[s + x * stride] = v;
            }
        }
    }
}
