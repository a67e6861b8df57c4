//! Surface and volume meshes, and the checks that make them fit for solvers.
//!
//! - [`TriMesh`]: a triangle surface in world mm with one internal structure
//!   label per face; [`TetMesh`]: a tetrahedral volume with one region per tet.
//! - Invariant checks on [`TriMesh`] ([`TriMesh::report`] gathers them all in
//!   a serialisable [`TopologyReport`]): edge manifoldness, closedness,
//!   consistent orientation, Euler characteristic, face components, enclosed
//!   volume (divergence theorem), area.
//! - Extraction ([`extract_level_set`], [`extract_structure`],
//!   [`extract_occupancy`]): marching tetrahedra, which guarantees closed,
//!   edge-manifold, consistently outward-oriented surfaces with no duplicate
//!   vertices (see `marching.rs` for why).
//! - [`taubin_smooth`]: non-shrinking smoothing that keeps connectivity.
//! - [`rasterize`]: closed labelled surfaces back to a label map.
//!
//! Definitions used by the checks (an "edge" is an unordered vertex pair used
//! by at least one face):
//! - *edge manifold*: no edge is shared by more than two faces;
//! - *closed*: no edge is used by exactly one face (no boundary);
//! - a closed edge-manifold mesh therefore has every edge shared by exactly two faces;
//! - *consistently oriented*: every edge used by two or more faces is traversed
//!   equally often in each direction (once each way on a manifold);
//! - *outward*: the signed enclosed volume is positive.

pub mod io;
pub(crate) mod marching;
pub mod quality;
pub mod rasterize;
mod smooth;
pub mod untangle;

pub use marching::{
    extract_level_set, extract_occupancy, extract_structure, keep_largest_component,
};
pub use rasterize::rasterize;
pub use smooth::taubin_smooth;

use serde::Serialize;

use crate::base::geom::{cross, dot, norm, sub};

/// A triangle surface. Vertices are in world mm; `labels[f]` is the internal
/// structure label (1..=7, 0 for "none") of face `f`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// One label per triangle (same length as `triangles`).
    pub labels: Vec<u8>,
}

/// A tetrahedral mesh in VTK corner order; `regions[t]` is tet `t`'s region.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TetMesh {
    pub vertices: Vec<[f64; 3]>,
    pub tets: Vec<[u32; 4]>,
    pub regions: Vec<u8>,
}

/// Every invariant check of a [`TriMesh`] at once (for logs and JSON reports).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TopologyReport {
    pub vertices: usize,
    pub triangles: usize,
    pub edges: usize,
    /// Edges used by exactly one face.
    pub boundary_edges: usize,
    /// Edges used by more than two faces.
    pub non_manifold_edges: usize,
    /// Interior edges not traversed equally often in each direction.
    pub misoriented_edges: usize,
    /// Faces that repeat a vertex index.
    pub degenerate_triangles: usize,
    /// Vertices exactly equal (all three coordinates) to an earlier vertex.
    pub duplicate_vertices: usize,
    pub edge_manifold: bool,
    pub closed: bool,
    pub consistently_oriented: bool,
    pub euler_characteristic: i64,
    pub components: usize,
    pub signed_volume_mm3: f64,
    pub outward: bool,
    pub surface_area_mm2: f64,
}

/// Edge statistics from one sort of all half-edges.
#[derive(Clone, Copy, Debug, Default)]
struct EdgeStats {
    edges: usize,
    boundary: usize,
    non_manifold: usize,
    misoriented: usize,
}

impl TriMesh {
    /// The half-edges `(undirected key, face, forward)`, sorted by key, so that
    /// all uses of one edge are adjacent.
    fn sorted_half_edges(&self) -> Vec<(u64, u32, bool)> {
        let mut h = Vec::with_capacity(self.triangles.len() * 3);
        for (f, t) in self.triangles.iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
                h.push((key, f as u32, a < b));
            }
        }
        h.sort_unstable_by_key(|x| x.0);
        h
    }

    /// Calls `f` with every run of half-edges that share one undirected edge.
    fn for_each_edge(half: &[(u64, u32, bool)], mut f: impl FnMut(&[(u64, u32, bool)])) {
        let mut start = 0;
        while start < half.len() {
            let mut end = start + 1;
            while end < half.len() && half[end].0 == half[start].0 {
                end += 1;
            }
            f(&half[start..end]);
            start = end;
        }
    }

    fn edge_stats(&self) -> EdgeStats {
        let half = self.sorted_half_edges();
        let mut s = EdgeStats::default();
        Self::for_each_edge(&half, |run| {
            s.edges += 1;
            match run.len() {
                1 => s.boundary += 1,
                n => {
                    if n > 2 {
                        s.non_manifold += 1;
                    }
                    let forward = run.iter().filter(|x| x.2).count();
                    if 2 * forward != n {
                        s.misoriented += 1;
                    }
                }
            }
        });
        s
    }

    /// No edge is shared by more than two faces.
    pub fn edge_manifold(&self) -> bool {
        self.edge_stats().non_manifold == 0
    }

    /// No boundary edges (every edge has at least two faces). Together with
    /// [`TriMesh::edge_manifold`]: every edge is shared by exactly two faces.
    pub fn is_closed(&self) -> bool {
        self.edge_stats().boundary == 0
    }

    /// Every interior edge is traversed equally often in each direction.
    pub fn consistently_oriented(&self) -> bool {
        self.edge_stats().misoriented == 0
    }

    /// V - E + F (2 per closed genus-0 shell, 0 per torus). All vertices count,
    /// referenced or not.
    pub fn euler_characteristic(&self) -> i64 {
        let e = self.edge_stats().edges as i64;
        self.vertices.len() as i64 - e + self.triangles.len() as i64
    }

    /// Face components (faces joined when they share an edge): a component id
    /// per face, numbered in order of first appearance, and the count.
    pub fn connected_components(&self) -> (Vec<u32>, usize) {
        let mut uf = UnionFind::new(self.triangles.len());
        let half = self.sorted_half_edges();
        Self::for_each_edge(&half, |run| {
            for w in run.windows(2) {
                uf.union(w[0].1 as usize, w[1].1 as usize);
            }
        });
        let mut id_of_root = vec![u32::MAX; self.triangles.len()];
        let mut ids = Vec::with_capacity(self.triangles.len());
        let mut count = 0u32;
        for f in 0..self.triangles.len() {
            let r = uf.find(f);
            if id_of_root[r] == u32::MAX {
                id_of_root[r] = count;
                count += 1;
            }
            ids.push(id_of_root[r]);
        }
        (ids, count as usize)
    }

    /// Enclosed volume (mm^3) by the divergence theorem; positive when the
    /// faces are oriented outward. Measured from the vertex centroid to keep
    /// the sum well conditioned far from the world origin.
    pub fn signed_volume(&self) -> f64 {
        let o = self.centroid();
        let six_v: f64 = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| sub(self.vertices[i as usize], o));
                dot(a, cross(b, c))
            })
            .sum();
        six_v / 6.0
    }

    /// The signed volume is positive.
    pub fn is_outward(&self) -> bool {
        self.signed_volume() > 0.0
    }

    /// Total face area (mm^2).
    pub fn surface_area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize]);
                crate::base::geom::triangle_area(a, b, c)
            })
            .sum()
    }

    fn centroid(&self) -> [f64; 3] {
        let n = self.vertices.len().max(1) as f64;
        let mut c = [0.0; 3];
        for v in &self.vertices {
            for ax in 0..3 {
                c[ax] += v[ax];
            }
        }
        c.map(|x| x / n)
    }

    /// The faces for which `keep(face)` holds, with only the vertices they use
    /// (re-indexed in order of first use).
    pub fn filter_faces(&self, mut keep: impl FnMut(usize) -> bool) -> TriMesh {
        let mut new_index = vec![u32::MAX; self.vertices.len()];
        let mut out = TriMesh::default();
        for (f, t) in self.triangles.iter().enumerate() {
            if !keep(f) {
                continue;
            }
            let nt = t.map(|i| {
                let slot = &mut new_index[i as usize];
                if *slot == u32::MAX {
                    *slot = out.vertices.len() as u32;
                    out.vertices.push(self.vertices[i as usize]);
                }
                *slot
            });
            out.triangles.push(nt);
            out.labels.push(self.labels[f]);
        }
        out
    }

    /// The faces of one label, vertices re-indexed.
    pub fn submesh(&self, label: u8) -> TriMesh {
        self.filter_faces(|f| self.labels[f] == label)
    }

    /// The distinct face labels, ascending.
    pub fn label_set(&self) -> Vec<u8> {
        let mut seen = [false; 256];
        for &l in &self.labels {
            seen[l as usize] = true;
        }
        (0..=255u8).filter(|&l| seen[l as usize]).collect()
    }

    /// Concatenation (vertices are not shared between the parts).
    pub fn merge(meshes: &[TriMesh]) -> TriMesh {
        let mut out = TriMesh::default();
        for m in meshes {
            let off = out.vertices.len() as u32;
            out.vertices.extend_from_slice(&m.vertices);
            out.triangles
                .extend(m.triangles.iter().map(|t| t.map(|i| i + off)));
            out.labels.extend_from_slice(&m.labels);
        }
        out
    }

    /// For each vertex, the index of the first vertex with exactly the same
    /// coordinates (itself if none); -0.0 and 0.0 count as equal.
    fn first_equal_vertex(&self) -> Vec<u32> {
        let bits = |v: &[f64; 3]| v.map(|x| (x + 0.0).to_bits());
        let mut order: Vec<u32> = (0..self.vertices.len() as u32).collect();
        order.sort_unstable_by_key(|&i| (bits(&self.vertices[i as usize]), i));
        let mut first = (0..self.vertices.len() as u32).collect::<Vec<_>>();
        for w in order.windows(2) {
            let (a, b) = (w[0] as usize, w[1] as usize);
            if bits(&self.vertices[a]) == bits(&self.vertices[b]) {
                first[b] = first[a];
            }
        }
        first
    }

    /// Merges vertices with exactly equal coordinates, drops faces that
    /// collapse (repeat a vertex) and unused vertices; returns how many
    /// vertices were merged away.
    pub fn remove_duplicate_vertices(&mut self) -> usize {
        let first = self.first_equal_vertex();
        let merged = first
            .iter()
            .enumerate()
            .filter(|(i, &f)| *i as u32 != f)
            .count();
        for t in &mut self.triangles {
            *t = t.map(|i| first[i as usize]);
        }
        let tris = std::mem::take(&mut self.triangles);
        let keep: Vec<bool> = tris
            .iter()
            .map(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        let with_all = TriMesh {
            vertices: std::mem::take(&mut self.vertices),
            triangles: tris,
            labels: std::mem::take(&mut self.labels),
        };
        *self = with_all.filter_faces(|f| keep[f]);
        merged
    }

    /// All checks at once.
    pub fn report(&self) -> TopologyReport {
        let s = self.edge_stats();
        let first = self.first_equal_vertex();
        let signed_volume_mm3 = self.signed_volume();
        TopologyReport {
            vertices: self.vertices.len(),
            triangles: self.triangles.len(),
            edges: s.edges,
            boundary_edges: s.boundary,
            non_manifold_edges: s.non_manifold,
            misoriented_edges: s.misoriented,
            degenerate_triangles: self
                .triangles
                .iter()
                .filter(|t| t[0] == t[1] || t[1] == t[2] || t[0] == t[2])
                .count(),
            duplicate_vertices: first
                .iter()
                .enumerate()
                .filter(|(i, &f)| *i as u32 != f)
                .count(),
            edge_manifold: s.non_manifold == 0,
            closed: s.boundary == 0,
            consistently_oriented: s.misoriented == 0,
            euler_characteristic: self.vertices.len() as i64 - s.edges as i64
                + self.triangles.len() as i64,
            components: self.connected_components().1,
            signed_volume_mm3,
            outward: signed_volume_mm3 > 0.0,
            surface_area_mm2: self.surface_area(),
        }
    }
}

/// The face of `tet` opposite corner `skip`, its node ids sorted: the key
/// that two tets sharing the face agree on.
pub fn face_opposite(tet: &[u32; 4], skip: usize) -> [u32; 3] {
    let mut f = [0u32; 3];
    let mut k = 0;
    for (j, &n) in tet.iter().enumerate() {
        if j != skip {
            f[k] = n;
            k += 1;
        }
    }
    f.sort_unstable();
    f
}

/// Marks a face with no cell across in [`face_neighbours`].
pub const NO_CELL: u32 = u32::MAX;

/// The cell across each face of every tet (face k is opposite corner k,
/// [`face_opposite`]), [`NO_CELL`] where the face belongs to one cell only.
pub fn face_neighbours(tets: &[[u32; 4]]) -> Vec<[u32; 4]> {
    let mut across = vec![[NO_CELL; 4]; tets.len()];
    let mut first: std::collections::HashMap<[u32; 3], (u32, usize)> =
        std::collections::HashMap::with_capacity(2 * tets.len());
    for (c, t) in tets.iter().enumerate() {
        for k in 0..4 {
            match first.entry(face_opposite(t, k)) {
                std::collections::hash_map::Entry::Occupied(e) => {
                    let (o, j) = *e.get();
                    across[c][k] = o;
                    across[o as usize][j] = c as u32;
                }
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert((c as u32, k));
                }
            }
        }
    }
    across
}

/// Each cell's piece of `tets` (cells joined through shared faces), as a
/// representative cell index: equal for cells of one piece.
pub(crate) fn face_components(tets: &[[u32; 4]]) -> Vec<usize> {
    let mut sets = UnionFind::new(tets.len());
    for (c, across) in face_neighbours(tets).iter().enumerate() {
        for &o in across.iter().filter(|&&o| o != NO_CELL) {
            sets.union(c, o as usize);
        }
    }
    (0..tets.len()).map(|c| sets.find(c)).collect()
}

impl TetMesh {
    /// Signed volume of each tet (mm^3): positive when
    /// (p1-p0) x (p2-p0) . (p3-p0) > 0, VTK's corner order.
    pub fn signed_volumes(&self) -> Vec<f64> {
        self.tets
            .iter()
            .map(|t| {
                let [p0, p1, p2, p3] = t.map(|i| self.vertices[i as usize]);
                dot(cross(sub(p1, p0), sub(p2, p0)), sub(p3, p0)) / 6.0
            })
            .collect()
    }
}

/// Disjoint sets (path halving, union by size).
pub(crate) struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    pub(crate) fn new(n: usize) -> UnionFind {
        UnionFind {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    pub(crate) fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let grand = self.parent[self.parent[x] as usize];
            self.parent[x] = grand;
            x = grand as usize;
        }
        x
    }

    pub(crate) fn union(&mut self, a: usize, b: usize) {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        if self.size[ra] < self.size[rb] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb] = ra as u32;
        self.size[ra] += self.size[rb];
    }
}

/// `ModelFaceID` of the facets of the epicardium that are part of the
/// solid's base (`volume::conforming::domains::base_facets`): between the
/// patch tags (below 80) and the caps' (100 and up).
pub const SOLID_BASE_TAG: i32 = 90;
