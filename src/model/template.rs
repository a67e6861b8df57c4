//! Type templates: the type network's occupancy for a diagnosis evaluated
//! on a millimetre grid, and its conversion to a label map.
//!
//! Type space is the network cube itself (the template is what the flow
//! maps every patient of that type onto), so a voxel centre `x` (mm) is
//! evaluated at `mapping.to_cube(x)`.

use nalgebra::{Matrix4, Vector4};
use tch::{Kind, Tensor};

use crate::anatomy::{CubeMapping, Defect, Diagnosis};
use crate::labelmap::LabelMap;
use crate::model::network::Sdf4chd;
use crate::model::samples::CHANNELS;

/// Points per network call.
pub const TEMPLATE_BATCH: usize = 32_768;

/// `act(T_dec(T_enc(diagnosis), p))` at every voxel centre of the grid
/// (`dims`, voxel -> mm `affine`, x fastest), `p` the centre mapped to the
/// cube through `mapping`. Seven channels, each `dims` long, grid layout.
/// Batched, without gradients.
pub fn type_template_grid(
    model: &Sdf4chd,
    diagnosis: &Diagnosis,
    dims: [usize; 3],
    affine: &Matrix4<f64>,
    mapping: &CubeMapping,
) -> [Vec<f32>; CHANNELS] {
    let n = dims[0] * dims[1] * dims[2];
    let mut out: [Vec<f32>; CHANNELS] = std::array::from_fn(|_| Vec::with_capacity(n));
    let diag = Tensor::from_slice(&diagnosis.vector()).view([1, Defect::COUNT as i64]);
    let [nx, ny, _] = dims;
    tch::no_grad(|| {
        let mut start = 0;
        while start < n {
            let len = TEMPLATE_BATCH.min(n - start);
            let mut pts = Vec::with_capacity(3 * len);
            for v in start..start + len {
                let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
                let w = affine * Vector4::new(i as f64, j as f64, k as f64, 1.0);
                pts.extend(mapping.to_cube([w[0], w[1], w[2]]).map(|x| x as f32));
            }
            let p = Tensor::from_slice(&pts).view([1, len as i64, 3]);
            let occ = model
                .type_template(&p, &diag)
                .to_kind(Kind::Float)
                .contiguous()
                .view([-1]);
            let mut flat = vec![0f32; len * CHANNELS];
            occ.copy_data(&mut flat, len * CHANNELS);
            for row in flat.chunks_exact(CHANNELS) {
                for (c, x) in row.iter().enumerate() {
                    out[c].push(*x);
                }
            }
            start += len;
        }
    });
    out
}

/// A `size`^3 isotropic grid covering the cube `[-1, 1]^3` of `mapping`
/// exactly (voxel faces on the cube's faces): dims and voxel -> mm affine.
pub fn cube_grid(mapping: &CubeMapping, size: usize) -> ([usize; 3], Matrix4<f64>) {
    let spacing = 2.0 * mapping.half_extent_mm / size as f64;
    let mut a = Matrix4::identity();
    for ax in 0..3 {
        a[(ax, ax)] = spacing;
        a[(ax, 3)] = mapping.center_mm[ax] - mapping.half_extent_mm + 0.5 * spacing;
    }
    ([size; 3], a)
}

/// Occupancy channels to labels, as the reference's Dice: argmax channel + 1
/// (the first on ties), background where every channel is below 0.5.
pub fn occupancy_to_labels(
    channels: &[Vec<f32>; CHANNELS],
    dims: [usize; 3],
    affine: Matrix4<f64>,
) -> LabelMap {
    let mut map = LabelMap::new(dims, affine);
    for (v, label) in map.data.iter_mut().enumerate() {
        let mut best = 0;
        for c in 1..CHANNELS {
            if channels[c][v] > channels[best][v] {
                best = c;
            }
        }
        *label = if channels[best][v] < 0.5 {
            0
        } else {
            best as u8 + 1
        };
    }
    map
}

/// The type template of `diagnosis` as a label map on a `size`^3 grid
/// over the model's cube.
pub fn type_template_label_map(
    model: &Sdf4chd,
    mapping: &CubeMapping,
    diagnosis: &Diagnosis,
    size: usize,
) -> LabelMap {
    let (dims, affine) = cube_grid(mapping, size);
    let occ = type_template_grid(model, diagnosis, dims, &affine, mapping);
    occupancy_to_labels(&occ, dims, affine)
}
