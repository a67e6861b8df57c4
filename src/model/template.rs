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

/// `act(T_dec(T_enc(diagnosis), p))` at cube points `p` (`[x, y, z]` in
/// [-1, 1]^3): seven channels per point. Batched, without gradients.
pub fn type_template_at(model: &Sdf4chd, diagnosis: &Diagnosis, cube_points: &[[f32; 3]]) -> Vec<[f32; CHANNELS]> {
    let diag = Tensor::from_slice(&diagnosis.vector()).view([1, Defect::COUNT as i64]);
    let mut out = Vec::with_capacity(cube_points.len());
    tch::no_grad(|| {
        for chunk in cube_points.chunks(TEMPLATE_BATCH) {
            let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
            let p = Tensor::from_slice(&flat).view([1, chunk.len() as i64, 3]);
            let occ = model.type_template(&p, &diag).to_kind(Kind::Float).contiguous().view([-1]);
            let mut values = vec![0f32; chunk.len() * CHANNELS];
            occ.copy_data(&mut values, chunk.len() * CHANNELS);
            out.extend(values.chunks_exact(CHANNELS).map(|row| <[f32; CHANNELS]>::try_from(row).expect("7 channels")));
        }
    });
    out
}

/// The cube point of voxel `v` of a grid (`dims`, voxel -> mm `affine`,
/// x fastest).
fn voxel_cube_point(v: usize, dims: [usize; 3], affine: &Matrix4<f64>, mapping: &CubeMapping) -> [f32; 3] {
    let [nx, ny, _] = dims;
    let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
    let w = affine * Vector4::new(i as f64, j as f64, k as f64, 1.0);
    mapping.to_cube([w[0], w[1], w[2]]).map(|x| x as f32)
}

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
    let points: Vec<[f32; 3]> = (0..n).map(|v| voxel_cube_point(v, dims, affine, mapping)).collect();
    let occ = type_template_at(model, diagnosis, &points);
    std::array::from_fn(|c| occ.iter().map(|row| row[c]).collect())
}

/// The label of one voxel's occupancies: argmax channel + 1 (the first on
/// ties), background (0) where every channel is below 0.5.
pub fn occupancy_label(row: &[f32; CHANNELS]) -> u8 {
    let mut best = 0;
    for c in 1..CHANNELS {
        if row[c] > row[best] {
            best = c;
        }
    }
    if row[best] < 0.5 {
        0
    } else {
        best as u8 + 1
    }
}

/// The type template as a label map on a `coarse * 2^levels` grid over the
/// model's cube, evaluated coarse to fine: the coarse grid is evaluated
/// everywhere; at each finer level only the children of voxels whose label
/// differs from one of their 26 neighbours are evaluated, the others
/// inherit their parent's label. (The reference evaluates 64^3 and refines
/// to 128^3 the same way.) Features thinner than a coarse voxel that no
/// coarse label hints at are missed, as in any such scheme.
pub fn type_template_refined(
    model: &Sdf4chd,
    mapping: &CubeMapping,
    diagnosis: &Diagnosis,
    coarse: usize,
    levels: usize,
) -> LabelMap {
    let (dims, affine) = cube_grid(mapping, coarse);
    let mut map = occupancy_to_labels(&type_template_grid(model, diagnosis, dims, &affine, mapping), dims, affine);
    for _ in 0..levels {
        map = refine_once(model, mapping, diagnosis, &map);
    }
    map
}

/// Voxels whose label differs from one of their 26 neighbours.
fn label_boundary(map: &LabelMap) -> Vec<bool> {
    let [nx, ny, nz] = map.dims;
    let mut out = vec![false; map.data.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let v = map.index(i, j, k);
                let l = map.data[v];
                let mut differs = false;
                'n: for dk in -1i64..=1 {
                    for dj in -1i64..=1 {
                        for di in -1i64..=1 {
                            let (a, b, c) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                            if a < 0 || b < 0 || c < 0 || a >= nx as i64 || b >= ny as i64 || c >= nz as i64 {
                                continue;
                            }
                            if map.data[map.index(a as usize, b as usize, c as usize)] != l {
                                differs = true;
                                break 'n;
                            }
                        }
                    }
                }
                out[v] = differs;
            }
        }
    }
    out
}

fn refine_once(model: &Sdf4chd, mapping: &CubeMapping, diagnosis: &Diagnosis, coarse: &LabelMap) -> LabelMap {
    let size = coarse.dims[0] * 2;
    let (dims, affine) = cube_grid(mapping, size);
    let mut fine = LabelMap::new(dims, affine);
    let uncertain = label_boundary(coarse);
    let mut todo = Vec::new();
    for v in 0..fine.data.len() {
        let (i, j, k) = (v % size, (v / size) % size, v / (size * size));
        let parent = coarse.index(i / 2, j / 2, k / 2);
        if uncertain[parent] {
            todo.push(v);
        } else {
            fine.data[v] = coarse.data[parent];
        }
    }
    let points: Vec<[f32; 3]> = todo.iter().map(|&v| voxel_cube_point(v, dims, &affine, mapping)).collect();
    for (v, row) in todo.iter().zip(type_template_at(model, diagnosis, &points)) {
        fine.data[*v] = occupancy_label(&row);
    }
    fine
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

/// Occupancy channels to labels, as the reference's Dice: see
/// [`occupancy_label`].
pub fn occupancy_to_labels(channels: &[Vec<f32>; CHANNELS], dims: [usize; 3], affine: Matrix4<f64>) -> LabelMap {
    let mut map = LabelMap::new(dims, affine);
    for (v, label) in map.data.iter_mut().enumerate() {
        *label = occupancy_label(&std::array::from_fn(|c| channels[c][v]));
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
