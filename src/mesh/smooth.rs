//! Taubin lambda|mu smoothing (Taubin 1995): a shrinking Laplacian step
//! (lambda = 0.5) followed by an inflating one (mu = -0.53). The pair acts as
//! a low-pass filter: staircase noise from voxel masks is removed while the
//! low frequencies (overall shape, and so the enclosed volume) pass almost
//! unchanged, unlike plain Laplacian smoothing, which shrinks every step.
//! Only positions move; connectivity (and so closedness, manifoldness and
//! genus) is kept.

use rayon::prelude::*;

use super::TriMesh;

const LAMBDA: f64 = 0.5;
const MU: f64 = -0.53;

/// Vertex neighbours (via face edges) in compressed rows: neighbours of v are
/// `adj[start[v]..start[v + 1]]`.
struct Neighbours {
    start: Vec<usize>,
    adj: Vec<u32>,
}

impl Neighbours {
    fn new(mesh: &TriMesh) -> Neighbours {
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(mesh.triangles.len() * 6);
        for t in &mesh.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                pairs.push((a, b));
                pairs.push((b, a));
            }
        }
        pairs.par_sort_unstable();
        pairs.dedup();
        let mut start = vec![0usize; mesh.vertices.len() + 1];
        for &(a, _) in &pairs {
            start[a as usize + 1] += 1;
        }
        for v in 0..mesh.vertices.len() {
            start[v + 1] += start[v];
        }
        Neighbours {
            start,
            adj: pairs.into_iter().map(|p| p.1).collect(),
        }
    }
}

/// One uniform-Laplacian step: p += factor * (mean of neighbours - p).
/// Vertices without neighbours stay put.
fn laplacian_step(points: &[[f64; 3]], nb: &Neighbours, factor: f64) -> Vec<[f64; 3]> {
    (0..points.len())
        .into_par_iter()
        .map(|v| {
            let ns = &nb.adj[nb.start[v]..nb.start[v + 1]];
            let p = points[v];
            if ns.is_empty() {
                return p;
            }
            let mut mean = [0.0; 3];
            for &n in ns {
                for ax in 0..3 {
                    mean[ax] += points[n as usize][ax];
                }
            }
            let k = ns.len() as f64;
            std::array::from_fn(|ax| p[ax] + factor * (mean[ax] / k - p[ax]))
        })
        .collect()
}

/// `iterations` Taubin passes (each one lambda step and one mu step).
pub fn taubin_smooth(mesh: &mut TriMesh, iterations: usize) {
    if iterations == 0 || mesh.triangles.is_empty() {
        return;
    }
    let nb = Neighbours::new(mesh);
    let mut points = std::mem::take(&mut mesh.vertices);
    for _ in 0..iterations {
        points = laplacian_step(&points, &nb, LAMBDA);
        points = laplacian_step(&points, &nb, MU);
    }
    mesh.vertices = points;
}
