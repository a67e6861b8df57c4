//! Voxel geometry on a phantom grid (isotropic, axis-aligned): centres,
//! distance fields of any voxel set, geodesic distances inside a
//! structure, contact faces, and painting of tubes and cylinders.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::Vector3;

use crate::base::anatomy::Structure;
use crate::labelmap::LabelMap;

pub type V3 = Vector3<f64>;

/// Voxel size (mm) of an isotropic grid.
pub fn spacing(map: &LabelMap) -> f64 {
    map.spacing()[0]
}

/// World centre (mm) of voxel `v`.
pub fn centre(map: &LabelMap, v: usize) -> V3 {
    let [nx, ny, _] = map.dims;
    let w = map.world([
        (v % nx) as f64,
        ((v / nx) % ny) as f64,
        (v / (nx * ny)) as f64,
    ]);
    V3::new(w[0], w[1], w[2])
}

/// The voxel whose centre is nearest to `p`, if inside the grid.
pub fn voxel_at(map: &LabelMap, p: V3) -> Option<usize> {
    let h = spacing(map);
    let mut ijk = [0usize; 3];
    for a in 0..3 {
        let f = ((p[a] - map.affine[(a, 3)]) / h).round();
        if f < 0.0 || f >= map.dims[a] as f64 {
            return None;
        }
        ijk[a] = f as usize;
    }
    Some(map.index(ijk[0], ijk[1], ijk[2]))
}

/// The face neighbours of voxel `v` inside the grid.
pub fn face_neighbours(map: &LabelMap, v: usize) -> impl Iterator<Item = usize> {
    let [nx, ny, nz] = map.dims;
    let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
    let s = nx * ny;
    [
        (i > 0).then(|| v - 1),
        (i + 1 < nx).then(|| v + 1),
        (j > 0).then(|| v - nx),
        (j + 1 < ny).then(|| v + nx),
        (k > 0).then(|| v - s),
        (k + 1 < nz).then(|| v + s),
    ]
    .into_iter()
    .flatten()
}

/// Signed distance (mm, negative inside) of the voxel set `inside`.
pub fn signed_distance_of(map: &LabelMap, inside: impl Fn(u8) -> bool) -> Vec<f32> {
    // The exact transform of the distance module, on the set as label 1 (LV).
    let mask = LabelMap {
        dims: map.dims,
        data: map.data.iter().map(|&l| inside(l) as u8).collect(),
        affine: map.affine,
    };
    crate::labelmap::distance::signed_distance(&mask, Structure::LV)
}

/// Distance (mm) from every voxel centre to the nearest voxel of the set
/// `inside` (0 on the set; the grid diagonal where the set is empty).
pub fn distance_to(map: &LabelMap, inside: impl Fn(u8) -> bool) -> Vec<f32> {
    let mut d = signed_distance_of(map, inside);
    d.iter_mut().for_each(|x| *x = x.max(0.0));
    d
}

/// Signed distance (mm, negative inside) of structure `s`.
pub fn signed(map: &LabelMap, s: Structure) -> Vec<f32> {
    crate::labelmap::distance::signed_distance(map, s)
}

/// Central-difference gradient of a field at voxel `v` (per mm).
pub fn gradient(map: &LabelMap, field: &[f32], v: usize) -> V3 {
    let [nx, ny, nz] = map.dims;
    let ijk = [v % nx, (v / nx) % ny, v / (nx * ny)];
    let strides = [1, nx, nx * ny];
    let n = [nx, ny, nz];
    let mut g = V3::zeros();
    for a in 0..3 {
        let lo = if ijk[a] > 0 { v - strides[a] } else { v };
        let hi = if ijk[a] + 1 < n[a] { v + strides[a] } else { v };
        let steps = ((hi - lo) / strides[a]).max(1) as f64;
        g[a] = (field[hi] - field[lo]) as f64 / (steps * spacing(map));
    }
    g
}

/// Geodesic distance (mm) inside the voxels labelled `label`, from the
/// seed voxels (Dijkstra over the 26-neighbourhood); infinite elsewhere.
pub fn geodesic(map: &LabelMap, label: u8, seeds: &[usize]) -> Vec<f32> {
    let [nx, ny, nz] = map.dims;
    let h = spacing(map) as f32;
    let mut dist = vec![f32::INFINITY; map.data.len()];
    let mut heap = BinaryHeap::new();
    for &s in seeds {
        dist[s] = 0.0;
        heap.push(Reverse((0u32, s)));
    }
    while let Some(Reverse((bits, v))) = heap.pop() {
        let d = f32::from_bits(bits);
        if d > dist[v] {
            continue;
        }
        let (i, j, k) = (
            (v % nx) as isize,
            ((v / nx) % ny) as isize,
            (v / (nx * ny)) as isize,
        );
        for dk in -1..=1isize {
            for dj in -1..=1isize {
                for di in -1..=1isize {
                    let (a, b, c) = (i + di, j + dj, k + dk);
                    if (di, dj, dk) == (0, 0, 0)
                        || a < 0
                        || b < 0
                        || c < 0
                        || a >= nx as isize
                        || b >= ny as isize
                        || c >= nz as isize
                    {
                        continue;
                    }
                    let w = a as usize + nx * (b as usize + ny * c as usize);
                    if map.data[w] != label {
                        continue;
                    }
                    let step = h * ((di * di + dj * dj + dk * dk) as f32).sqrt();
                    if d + step < dist[w] {
                        dist[w] = d + step;
                        heap.push(Reverse(((d + step).to_bits(), w)));
                    }
                }
            }
        }
    }
    dist
}

/// Voxels of `a` with a face neighbour of `b`.
pub fn touching(map: &LabelMap, a: Structure, b: Structure) -> Vec<usize> {
    (0..map.data.len())
        .filter(|&v| {
            map.data[v] == a.label() && face_neighbours(map, v).any(|w| map.data[w] == b.label())
        })
        .collect()
}

/// The shared faces of two structures: a valve, a root or a defect.
#[derive(Clone, Copy, Debug)]
pub struct Opening {
    /// Mean of the face centres (mm).
    pub centre: V3,
    /// Mean direction from `a` to `b` (unit).
    pub normal: V3,
    pub area_mm2: f64,
    /// Radius of the disc of that area (mm).
    pub radius_mm: f64,
}

/// The faces `a` shares with `b`, or `None` when they do not touch.
pub fn opening(map: &LabelMap, a: Structure, b: Structure) -> Option<Opening> {
    let (mut sum, mut dir, mut n) = (V3::zeros(), V3::zeros(), 0usize);
    for v in touching(map, a, b) {
        let ca = centre(map, v);
        for w in face_neighbours(map, v).filter(|&w| map.data[w] == b.label()) {
            let cb = centre(map, w);
            sum += (ca + cb) / 2.0;
            dir += cb - ca;
            n += 1;
        }
    }
    let h = spacing(map);
    (n > 0).then(|| {
        let area_mm2 = n as f64 * h * h;
        Opening {
            centre: sum / n as f64,
            normal: dir.normalize(),
            area_mm2,
            radius_mm: (area_mm2 / std::f64::consts::PI).sqrt(),
        }
    })
}

/// Every voxel whose centre lies within `radius(t)` of the polyline
/// `points` (t in 0..1 along it) and whose label passes `may_paint` gets
/// `label`.
pub fn paint_tube(
    map: &mut LabelMap,
    points: &[V3],
    radius: &dyn Fn(f64) -> f64,
    label: u8,
    may_paint: &dyn Fn(u8) -> bool,
) {
    let h = spacing(map);
    let last = (points.len() - 1).max(1) as f64;
    for (n, p) in points.iter().enumerate() {
        let r = radius(n as f64 / last);
        let reach = (r / h).ceil() as isize + 1;
        let Some(c) = voxel_at_clamped(map, *p) else {
            continue;
        };
        for dk in -reach..=reach {
            for dj in -reach..=reach {
                for di in -reach..=reach {
                    let q = [c[0] + di, c[1] + dj, c[2] + dk];
                    if (0..3).any(|a| q[a] < 0 || q[a] >= map.dims[a] as isize) {
                        continue;
                    }
                    let v = map.index(q[0] as usize, q[1] as usize, q[2] as usize);
                    if (centre(map, v) - p).norm() <= r && may_paint(map.data[v]) {
                        map.data[v] = label;
                    }
                }
            }
        }
    }
}

/// Index coordinates of the voxel nearest `p`, possibly outside the grid
/// by less than a tube's reach; `None` when far outside.
fn voxel_at_clamped(map: &LabelMap, p: V3) -> Option<[isize; 3]> {
    let h = spacing(map);
    let q: [isize; 3] = std::array::from_fn(|a| ((p[a] - map.affine[(a, 3)]) / h).round() as isize);
    let far = (0..3).any(|a| q[a] < -64 || q[a] > map.dims[a] as isize + 64);
    (!far).then_some(q)
}

/// Points of the cubic Bezier curve from `a` (leaving along `ta`) to `b`
/// (arriving along `tb`), spaced about `step` mm apart.
pub fn bezier(a: V3, ta: V3, b: V3, tb: V3, reach: f64, step: f64) -> Vec<V3> {
    let (p1, p2) = (a + ta * reach, b - tb * reach);
    bezier_through(&[a, p1, p2, b], step)
}

/// Points of the cubic Bezier curve with control points `c`.
pub fn bezier_through(c: &[V3; 4], step: f64) -> Vec<V3> {
    let length = (c[1] - c[0]).norm() + (c[2] - c[1]).norm() + (c[3] - c[2]).norm();
    let n = ((length / step).ceil() as usize).max(2);
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let u = 1.0 - t;
            c[0] * u * u * u + c[1] * 3.0 * u * u * t + c[2] * 3.0 * u * t * t + c[3] * t * t * t
        })
        .collect()
}
