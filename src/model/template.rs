//! Type templates: the type network's occupancy for a diagnosis evaluated
//! on a millimetre grid, and its conversion to a label map.
//!
//! Type space is the network cube itself (the template is what the flow
//! maps every patient of that type onto), so a voxel centre `x` (mm) is
//! evaluated at `mapping.to_cube(x)`.

use nalgebra::{Matrix4, Vector4};
use tch::{Kind, Tensor};

use crate::base::anatomy::{CubeMapping, Defect, Diagnosis};
use crate::labelmap::LabelMap;
use crate::model::network::Sdf4chd;
use crate::model::samples::CHANNELS;

/// Points per network call.
pub const TEMPLATE_BATCH: usize = 32_768;

/// `act(T_dec(T_enc(diagnosis), p))` at cube points `p` (`[x, y, z]` in
/// [-1, 1]^3): seven channels per point. Batched, without gradients.
pub fn type_template_at(
    model: &Sdf4chd,
    diagnosis: &Diagnosis,
    cube_points: &[[f32; 3]],
) -> Vec<[f32; CHANNELS]> {
    let diag = Tensor::from_slice(&diagnosis.vector()).view([1, Defect::COUNT as i64]);
    let mut out = Vec::with_capacity(cube_points.len());
    tch::no_grad(|| {
        for chunk in cube_points.chunks(TEMPLATE_BATCH) {
            let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
            let p = Tensor::from_slice(&flat).view([1, chunk.len() as i64, 3]);
            let occ = model
                .type_template(&p, &diag)
                .to_kind(Kind::Float)
                .contiguous()
                .view([-1]);
            let mut values = vec![0f32; chunk.len() * CHANNELS];
            occ.copy_data(&mut values, chunk.len() * CHANNELS);
            out.extend(
                values
                    .chunks_exact(CHANNELS)
                    .map(|row| <[f32; CHANNELS]>::try_from(row).expect("7 channels")),
            );
        }
    });
    out
}

/// The cube point of voxel `v` of a grid (`dims`, voxel -> mm `affine`,
/// x fastest).
fn voxel_cube_point(
    v: usize,
    dims: [usize; 3],
    affine: &Matrix4<f64>,
    mapping: &CubeMapping,
) -> [f32; 3] {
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
    let points: Vec<[f32; 3]> = (0..n)
        .map(|v| voxel_cube_point(v, dims, affine, mapping))
        .collect();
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

/// Occupancy margin below which a voxel's label counts as uncertain in
/// [`refine_coarse_to_fine`]: the distance of the winning channel from the
/// 0.5 cut-off or from the runner-up, whichever is smaller. Chosen by
/// `cargo bench --bench generate`, which compares the refined label maps
/// of the shipped model with the dense 128^3 grid's: identical for all
/// seven sweep types at this margin (32^3 refined twice), 2 to 35 voxels
/// off at 0.05, 15 to 77 at 0 (label changes only).
pub const REFINE_MARGIN: f32 = 0.1;

/// The decision margin of one voxel's occupancies (see [`REFINE_MARGIN`]).
pub fn decision_margin(row: &[f32; CHANNELS]) -> f32 {
    let (mut top, mut second) = (f32::MIN, f32::MIN);
    for &v in row {
        if v > top {
            second = top;
            top = v;
        } else if v > second {
            second = v;
        }
    }
    if top < 0.5 {
        0.5 - top
    } else {
        (top - 0.5).min(top - second)
    }
}

/// A coarse-to-fine label map and the number of points the network was
/// evaluated at.
pub struct Refined {
    pub map: LabelMap,
    pub evaluations: usize,
}

/// The type template as a label map on a `coarse * 2^levels` grid over the
/// model's cube, evaluated coarse to fine (see [`refine_coarse_to_fine`]).
pub fn type_template_refined(
    model: &Sdf4chd,
    mapping: &CubeMapping,
    diagnosis: &Diagnosis,
    coarse: usize,
    levels: usize,
) -> Refined {
    refine_coarse_to_fine(
        &mut |p| type_template_at(model, diagnosis, p),
        mapping,
        coarse,
        levels,
        REFINE_MARGIN,
    )
}

/// The network's occupancy of a batch of cube points (7 channels each).
pub type OccupancyFn<'a> = dyn FnMut(&[[f32; 3]]) -> Vec<[f32; CHANNELS]> + 'a;

/// Coarse-to-fine evaluation of an occupancy field (`evaluate`: cube points
/// -> seven channels) on a `coarse * 2^levels` grid over the cube. The
/// coarse grid is evaluated everywhere. At each finer level a voxel sits
/// inside the cube spanned by its parent and the parent's 7 neighbours
/// towards it (its octant); it inherits the parent's label when those 8
/// share that label with a margin of at least `margin`, and is evaluated
/// otherwise. The reference refines every child of a coarse voxel whose 26
/// neighbours are not all alike; looking only towards the child halves
/// that, and the margin test catches thin features (a septum, a gap
/// between pools) that lower the occupancies around them without flipping
/// a coarse label. Features that leave no trace on the coarse grid are
/// missed, as in any such scheme.
pub fn refine_coarse_to_fine(
    evaluate: &mut OccupancyFn,
    mapping: &CubeMapping,
    coarse: usize,
    levels: usize,
    margin: f32,
) -> Refined {
    let (dims, affine) = cube_grid(mapping, coarse);
    let n = dims[0] * dims[1] * dims[2];
    let points: Vec<[f32; 3]> = (0..n)
        .map(|v| voxel_cube_point(v, dims, &affine, mapping))
        .collect();
    let rows = evaluate(&points);
    let mut map = LabelMap::new(dims, affine);
    let mut certain = vec![false; n];
    for (v, row) in rows.iter().enumerate() {
        map.data[v] = occupancy_label(row);
        certain[v] = decision_margin(row) >= margin;
    }
    let mut evaluations = n;
    for _ in 0..levels {
        let (fine, fine_certain, count) = refine_once(evaluate, mapping, &map, &certain, margin);
        map = fine;
        certain = fine_certain;
        evaluations += count;
    }
    Refined { map, evaluations }
}

/// Whether fine voxel `(i, j, k)` takes its parent's label without an
/// evaluation: its octant block of the coarse grid is uniform and certain.
fn inherits(coarse: &LabelMap, certain: &[bool], i: usize, j: usize, k: usize) -> bool {
    let [nx, ny, nz] = coarse.dims;
    let (pi, pj, pk) = (i / 2, j / 2, k / 2);
    let label = coarse.data[coarse.index(pi, pj, pk)];
    // Towards the child: +1 for an odd index, -1 for an even one, clamped.
    let step = |p: usize, odd: bool, n: usize| {
        if odd {
            (p + 1).min(n - 1)
        } else {
            p.saturating_sub(1)
        }
    };
    let (qi, qj, qk) = (
        step(pi, i % 2 == 1, nx),
        step(pj, j % 2 == 1, ny),
        step(pk, k % 2 == 1, nz),
    );
    for c in [pk, qk] {
        for b in [pj, qj] {
            for a in [pi, qi] {
                let v = coarse.index(a, b, c);
                if coarse.data[v] != label || !certain[v] {
                    return false;
                }
            }
        }
    }
    true
}

fn refine_once(
    evaluate: &mut OccupancyFn,
    mapping: &CubeMapping,
    coarse: &LabelMap,
    certain: &[bool],
    margin: f32,
) -> (LabelMap, Vec<bool>, usize) {
    let size = coarse.dims[0] * 2;
    let (dims, affine) = cube_grid(mapping, size);
    let mut fine = LabelMap::new(dims, affine);
    let mut fine_certain = vec![true; fine.data.len()];
    let mut todo = Vec::new();
    for v in 0..fine.data.len() {
        let (i, j, k) = (v % size, (v / size) % size, v / (size * size));
        if inherits(coarse, certain, i, j, k) {
            fine.data[v] = coarse.data[coarse.index(i / 2, j / 2, k / 2)];
        } else {
            todo.push(v);
        }
    }
    let points: Vec<[f32; 3]> = todo
        .iter()
        .map(|&v| voxel_cube_point(v, dims, &affine, mapping))
        .collect();
    for (v, row) in todo.iter().zip(evaluate(&points)) {
        fine.data[*v] = occupancy_label(&row);
        fine_certain[*v] = decision_margin(&row) >= margin;
    }
    (fine, fine_certain, todo.len())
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
pub fn occupancy_to_labels(
    channels: &[Vec<f32>; CHANNELS],
    dims: [usize; 3],
    affine: Matrix4<f64>,
) -> LabelMap {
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
