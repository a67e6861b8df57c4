//! Level-set surface extraction by marching tetrahedra.
//!
//! Guarantees, and why:
//! - **Closed and edge manifold.** Each grid cube is split into six tetrahedra
//!   around its main diagonal (the Freudenthal/Kuhn split: one tet per order
//!   in which the path from corner (0,0,0) to (1,1,1) steps along x, y, z).
//!   Every cube uses the same split, so neighbouring cubes split their shared
//!   face along the same diagonal and the tets form one conforming
//!   triangulation of the grid. Inside a tet the level set is linear, so it
//!   is one triangle or one quad with no ambiguity; pieces in neighbouring
//!   tets meet on the shared tet face along the same segment. (Classic
//!   marching-cubes tables are ambiguous on cube faces and can leave holes.)
//!   The grid is padded by one layer of "outside", so nothing touches the
//!   border and the surface is always closed.
//! - **No duplicate vertices.** A surface vertex is named by the grid edge it
//!   lies on (grid point index, step direction), never by its coordinates, so
//!   the pieces of neighbouring tets share vertices exactly. Vertices sit
//!   strictly inside their edge (the interpolation parameter is clamped away
//!   from 0 and 1 by 1e-4 of the edge), so two distinct vertices never
//!   coincide even where the field is exactly at the level on a grid point.
//! - **Outward.** Triangles are oriented from the tet's orientation so their
//!   normals point from inside to outside in index space; the affine's
//!   determinant sign decides whether that orientation survives the map to
//!   world mm, and faces are flipped when it does not (e.g. LAS images).
//! - **Deterministic.** Slabs are processed in parallel but concatenated in
//!   order and vertices are numbered by sorted edge key.
//!
//! Only cubes within one voxel of the inside region's bounding box can carry
//! surface, so the grid is cropped to it first (a heart structure fills a
//! small part of a CT volume).

use nalgebra::{Matrix4, Vector4};
use rayon::prelude::*;

use super::TriMesh;
use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::labelmap::LabelMap;

/// Vertices are kept this far (fraction of the edge) from the grid points.
const EDGE_CLAMP: f64 = 1e-4;

/// Axis orders of the six Freudenthal tets.
pub(crate) const AXIS_ORDERS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

/// +1 for an even permutation, -1 for an odd one.
fn parity(p: &[usize]) -> i32 {
    let mut inversions = 0;
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            if p[i] > p[j] {
                inversions += 1;
            }
        }
    }
    if inversions % 2 == 0 {
        1
    } else {
        -1
    }
}

/// Cube-corner codes (dx + 2 dy + 4 dz) of a Freudenthal tet's vertices; each
/// is a superset of the previous, so every tet edge steps by a {0,1}^3 offset.
fn tet_corners(order: [usize; 3]) -> [u8; 4] {
    let c1 = 1u8 << order[0];
    let c2 = c1 | (1u8 << order[1]);
    [0, c1, c2, 7]
}

/// A triangle as three tet edges, each a pair (i, j), i < j, of tet vertices.
type TetTri = [(u8, u8); 3];

/// Surface pieces of one tet for one inside pattern.
#[derive(Clone, Copy, Default)]
struct Case {
    tris: [TetTri; 2],
    count: u8,
}

fn edge(a: usize, b: usize) -> (u8, u8) {
    (a.min(b) as u8, a.max(b) as u8)
}

/// The pieces for a tet of orientation `sigma` (sign of det(v1-v0, v2-v0,
/// v3-v0)) whose vertices in `mask` (bit v = vertex v) are inside, oriented
/// with normals from inside to outside.
///
/// Rule used (checked on the unit corner tet): for a positive tet (a,b,c,d),
/// the triangle on edges (ab, ac, ad) faces away from a, and with a, b inside
/// the quad (ac, ad, bd, bc) faces away from a and b. Other vertex orders are
/// reduced to these through the parity of the permutation.
fn case(sigma: i32, mask: u8) -> Case {
    let inside: Vec<usize> = (0..4).filter(|v| mask & (1 << v) != 0).collect();
    let outside: Vec<usize> = (0..4).filter(|v| mask & (1 << v) == 0).collect();
    let mut c = Case::default();
    match inside.len() {
        1 | 3 => {
            // The odd vertex out, and the rest in ascending order.
            let (a, rest) = if inside.len() == 1 {
                (inside[0], &outside)
            } else {
                (outside[0], &inside)
            };
            let (b, cc, d) = (rest[0], rest[1], rest[2]);
            let positive = sigma * parity(&[a, b, cc, d]) > 0;
            let away_from_a = inside.len() == 1;
            let mut t = [edge(a, b), edge(a, cc), edge(a, d)];
            if positive != away_from_a {
                t.swap(1, 2);
            }
            c.tris[0] = t;
            c.count = 1;
        }
        2 => {
            let (a, b, cc, d) = (inside[0], inside[1], outside[0], outside[1]);
            let mut t0 = [edge(a, cc), edge(a, d), edge(b, d)];
            let mut t1 = [edge(a, cc), edge(b, d), edge(b, cc)];
            if sigma * parity(&[a, b, cc, d]) < 0 {
                t0.swap(1, 2);
                t1.swap(1, 2);
            }
            c.tris = [t0, t1];
            c.count = 2;
        }
        _ => {}
    }
    c
}

/// Everything the inner loop needs about the six tets.
struct Tables {
    corners: [[u8; 4]; 6],
    cases: [[Case; 16]; 6],
}

impl Tables {
    fn new() -> Tables {
        let mut t = Tables {
            corners: [[0; 4]; 6],
            cases: [[Case::default(); 16]; 6],
        };
        for (p, order) in AXIS_ORDERS.iter().enumerate() {
            t.corners[p] = tet_corners(*order);
            // det(e_o0, e_o0 + e_o1, e_o0 + e_o1 + e_o2) = det(e_o0, e_o1, e_o2).
            let sigma = parity(order);
            for mask in 0..16u8 {
                t.cases[p][mask as usize] = case(sigma, mask);
            }
        }
        t
    }
}

/// A cropped, padded grid of inside-ness `s` (inside iff s > 0); point (a,b,c)
/// is original voxel index (a,b,c) + `lo` (which may lie in the padding).
struct Grid {
    s: Vec<f32>,
    dims: [usize; 3],
    lo: [i64; 3],
}

impl Grid {
    #[inline]
    fn lin(&self, a: usize, b: usize, c: usize) -> usize {
        a + self.dims[0] * (b + self.dims[1] * c)
    }

    fn unlin(&self, i: usize) -> [usize; 3] {
        let a = i % self.dims[0];
        let r = i / self.dims[0];
        [a, r % self.dims[1], r / self.dims[1]]
    }

    /// The crop of an original grid of `dims` to `bbox` widened by one point
    /// (padding with `pad` beyond the original border); `s_at(index)` gives
    /// the inside-ness of an original voxel.
    fn crop(
        dims: [usize; 3],
        bbox: ([usize; 3], [usize; 3]),
        pad: f32,
        s_at: impl Fn(usize) -> f32 + Sync,
    ) -> Grid {
        let lo: [i64; 3] = std::array::from_fn(|ax| bbox.0[ax] as i64 - 1);
        let hi: [i64; 3] = std::array::from_fn(|ax| bbox.1[ax] as i64 + 1);
        let sd: [usize; 3] = std::array::from_fn(|ax| (hi[ax] - lo[ax] + 1) as usize);
        let layer = sd[0] * sd[1];
        let mut s = vec![pad; layer * sd[2]];
        s.par_chunks_mut(layer).enumerate().for_each(|(c, slab)| {
            let k = c as i64 + lo[2];
            if k < 0 || k >= dims[2] as i64 {
                return;
            }
            for b in 0..sd[1] {
                let j = b as i64 + lo[1];
                if j < 0 || j >= dims[1] as i64 {
                    continue;
                }
                for a in 0..sd[0] {
                    let i = a as i64 + lo[0];
                    if i >= 0 && i < dims[0] as i64 {
                        slab[a + sd[0] * b] =
                            s_at(i as usize + dims[0] * (j as usize + dims[1] * k as usize));
                    }
                }
            }
        });
        Grid { s, dims: sd, lo }
    }
}

/// Bounding box (inclusive voxel indices) of the voxels where `inside` holds.
fn bounding_box(
    dims: [usize; 3],
    inside: impl Fn(usize) -> bool + Sync,
) -> Option<([usize; 3], [usize; 3])> {
    let layer = dims[0] * dims[1];
    (0..dims[2])
        .into_par_iter()
        .filter_map(|k| {
            let mut bb: Option<([usize; 3], [usize; 3])> = None;
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    if inside(i + dims[0] * j + layer * k) {
                        let (lo, hi) = bb.get_or_insert(([i, j, k], [i, j, k]));
                        *lo = [lo[0].min(i), lo[1].min(j), k];
                        *hi = [hi[0].max(i), hi[1].max(j), k];
                    }
                }
            }
            bb
        })
        .reduce_with(|a, b| {
            (
                std::array::from_fn(|ax| a.0[ax].min(b.0[ax])),
                std::array::from_fn(|ax| a.1[ax].max(b.1[ax])),
            )
        })
}

/// The triangles of one slab of cubes (z index `c`) as triples of edge keys
/// `grid point index * 8 + step code`.
fn march_slab(g: &Grid, t: &Tables, c: usize, out: &mut Vec<[u64; 3]>) {
    let mut s = [0f32; 8];
    let mut base = [0usize; 8];
    for b in 0..g.dims[1] - 1 {
        for a in 0..g.dims[0] - 1 {
            let mut bits = 0u8;
            for code in 0..8 {
                let (dx, dy, dz) = (code & 1, (code >> 1) & 1, (code >> 2) & 1);
                base[code] = g.lin(a + dx, b + dy, c + dz);
                s[code] = g.s[base[code]];
                bits |= ((s[code] > 0.0) as u8) << code;
            }
            if bits == 0 || bits == 0xFF {
                continue;
            }
            for p in 0..6 {
                let corners = t.corners[p];
                let mask = (0..4).fold(0u8, |m, v| m | (((bits >> corners[v]) & 1) << v));
                let cs = &t.cases[p][mask as usize];
                for tri in &cs.tris[..cs.count as usize] {
                    out.push(tri.map(|(i, j)| {
                        let (ci, cj) = (corners[i as usize], corners[j as usize]);
                        base[ci as usize] as u64 * 8 + (cj - ci) as u64
                    }));
                }
            }
        }
    }
}

/// World position of the surface vertex on the grid edge named by `key`.
fn vertex_position(g: &Grid, affine: &Matrix4<f64>, key: u64) -> [f64; 3] {
    let p = (key / 8) as usize;
    let step = (key % 8) as usize;
    let d = [step & 1, (step >> 1) & 1, (step >> 2) & 1];
    let [a, b, c] = g.unlin(p);
    let q = g.lin(a + d[0], b + d[1], c + d[2]);
    let (sp, sq) = (g.s[p] as f64, g.s[q] as f64);
    let t = (sp / (sp - sq)).clamp(EDGE_CLAMP, 1.0 - EDGE_CLAMP);
    let ijk: [f64; 3] =
        std::array::from_fn(|ax| [a, b, c][ax] as f64 + g.lo[ax] as f64 + t * d[ax] as f64);
    let w = affine * Vector4::new(ijk[0], ijk[1], ijk[2], 1.0);
    [w[0], w[1], w[2]]
}

/// Marching tetrahedra over a cropped grid; every face gets `label`.
fn march(g: &Grid, affine: &Matrix4<f64>, label: u8) -> TriMesh {
    if g.dims.iter().any(|&n| n < 2) {
        return TriMesh::default();
    }
    let tables = Tables::new();
    let slabs: Vec<Vec<[u64; 3]>> = (0..g.dims[2] - 1)
        .into_par_iter()
        .map(|c| {
            let mut out = Vec::new();
            march_slab(g, &tables, c, &mut out);
            out
        })
        .collect();
    let keyed: Vec<[u64; 3]> = slabs.concat();
    let mut keys: Vec<u64> = keyed.iter().flatten().copied().collect();
    keys.par_sort_unstable();
    keys.dedup();
    let vertices: Vec<[f64; 3]> = keys
        .par_iter()
        .map(|&k| vertex_position(g, affine, k))
        .collect();
    // A reflecting affine turns outward index-space faces inward in world space.
    let flip = affine.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
    let triangles: Vec<[u32; 3]> = keyed
        .par_iter()
        .map(|tri| {
            let [i, j, k] =
                tri.map(|key| keys.binary_search(&key).expect("key was collected") as u32);
            if flip {
                [i, k, j]
            } else {
                [i, j, k]
            }
        })
        .collect();
    let labels = vec![label; triangles.len()];
    TriMesh {
        vertices,
        triangles,
        labels,
    }
}

fn check_len(len: usize, dims: [usize; 3], what: &str) -> Result<()> {
    let n = dims[0] * dims[1] * dims[2];
    if len != n {
        return Err(Error::Invalid(format!(
            "{what}: {len} values for a {}x{}x{} grid ({n} expected)",
            dims[0], dims[1], dims[2]
        )));
    }
    Ok(())
}

/// The surface `value == level` of a scalar grid (x fastest, voxel index ->
/// world mm through `affine`), enclosing the points with `value > level`
/// (`inside_above`) or `value < level`. Faces are labelled 0. NaN counts as
/// outside. The grid is padded with one layer as far outside as the most
/// extreme value in it, so surfaces cut by the border are capped there.
pub fn extract_level_set(
    values: &[f32],
    dims: [usize; 3],
    affine: &Matrix4<f64>,
    level: f32,
    inside_above: bool,
) -> Result<TriMesh> {
    check_len(values.len(), dims, "extract_level_set")?;
    let s_at = |i: usize| {
        let s = if inside_above {
            values[i] - level
        } else {
            level - values[i]
        };
        if s.is_nan() {
            f32::MIN_POSITIVE.copysign(-1.0)
        } else {
            s
        }
    };
    let Some(bbox) = bounding_box(dims, |i| s_at(i) > 0.0) else {
        return Ok(TriMesh::default());
    };
    let extreme = (0..values.len())
        .into_par_iter()
        .map(|i| s_at(i).abs())
        .reduce(|| 0.0, f32::max);
    let grid = Grid::crop(dims, bbox, -extreme, s_at);
    Ok(march(&grid, affine, 0))
}

/// The surface of one structure's binary mask at level 0.5 (vertices at edge
/// midpoints), faces labelled `s.label()`.
pub fn extract_structure(map: &LabelMap, s: Structure) -> TriMesh {
    let label = s.label();
    let is = |i: usize| map.data[i] == label;
    let Some(bbox) = bounding_box(map.dims, is) else {
        return TriMesh::default();
    };
    let grid = Grid::crop(map.dims, bbox, -0.5, |i| if is(i) { 0.5 } else { -0.5 });
    march(&grid, &map.affine, label)
}

/// The surfaces of seven occupancy channels (in [`Structure::ALL`] order,
/// inside where > 0.5), merged, each face labelled with its structure.
pub fn extract_occupancy(
    channels: &[Vec<f32>],
    dims: [usize; 3],
    affine: &Matrix4<f64>,
) -> Result<TriMesh> {
    if channels.len() != Structure::COUNT {
        return Err(Error::Invalid(format!(
            "extract_occupancy: {} channels ({} expected, one per structure)",
            channels.len(),
            Structure::COUNT
        )));
    }
    let mut parts = Vec::with_capacity(Structure::COUNT);
    for (s, values) in Structure::ALL.iter().zip(channels) {
        let mut m = extract_level_set(values, dims, affine, 0.5, true)
            .map_err(|e| Error::Invalid(format!("{e} (channel {s})")))?;
        m.labels.fill(s.label());
        parts.push(m);
    }
    Ok(TriMesh::merge(&parts))
}

/// For each face label, only the face component with the largest area
/// (islands and stray shells removed); unused vertices are dropped.
pub fn keep_largest_component(mesh: &TriMesh) -> TriMesh {
    let parts: Vec<TriMesh> = mesh
        .label_set()
        .into_iter()
        .map(|label| {
            let sub = mesh.submesh(label);
            let (ids, n) = sub.connected_components();
            let mut area = vec![0.0f64; n];
            for (f, t) in sub.triangles.iter().enumerate() {
                let [a, b, c] = t.map(|i| sub.vertices[i as usize]);
                area[ids[f] as usize] +=
                    0.5 * super::norm(super::cross(super::sub(b, a), super::sub(c, a)));
            }
            let best = (0..n).fold(0, |best, c| if area[c] > area[best] { c } else { best }) as u32;
            sub.filter_faces(|f| ids[f] == best)
        })
        .collect();
    TriMesh::merge(&parts)
}
