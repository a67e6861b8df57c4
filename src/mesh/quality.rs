//! Per-tetrahedron quality (signed volume, scaled Jacobian, radius-edge
//! ratio, dihedral angles) and a mesh's quality statistics, in Rust: the
//! gates, the untangling and the sliver repair all measure with these.

use crate::base::geom::{cross, dot, norm2, sub};
use serde::Serialize;

/// Quality of one tetrahedron.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TetQuality {
    /// `((p1-p0) x (p2-p0)) . (p3-p0) / 6`: positive in VTK corner order.
    pub signed_volume: f64,
    /// Verdict/VTK scaled Jacobian: the corner Jacobian divided by the
    /// largest product of the three edge lengths at a corner, times
    /// sqrt(2); 1 for a regular tetrahedron, 0 when flat, negative when
    /// inverted; 0 for a tetrahedron with all corners coincident.
    pub scaled_jacobian: f64,
    /// Circumradius over shortest edge: 0.612 for a regular tetrahedron,
    /// infinite when flat. Slivers can score about 0.707.
    pub radius_edge_ratio: f64,
    /// Smallest of the six dihedral angles, in degrees: 70.53 for a regular
    /// tetrahedron, near 0 for slivers and needles.
    pub min_dihedral_deg: f64,
}

/// Quality of the tetrahedron with corners `p` (VTK order).
pub fn tet_quality(p: [[f64; 3]; 4]) -> TetQuality {
    let e01 = sub(p[1], p[0]);
    let e02 = sub(p[2], p[0]);
    let e03 = sub(p[3], p[0]);
    let e12 = sub(p[2], p[1]);
    let e13 = sub(p[3], p[1]);
    let e23 = sub(p[3], p[2]);
    let jacobian = dot(cross(e01, e02), e03);
    let signed_volume = jacobian / 6.0;
    // Squared edge lengths.
    let l = [
        norm2(e01),
        norm2(e02),
        norm2(e03),
        norm2(e12),
        norm2(e13),
        norm2(e23),
    ];
    TetQuality {
        signed_volume,
        scaled_jacobian: scaled_jacobian(&l, jacobian),
        radius_edge_ratio: radius_edge_ratio([e01, e02, e03], &l, jacobian),
        min_dihedral_deg: min_dihedral_deg(&p),
    }
}

/// Verdict's tet_scaled_jacobian from the squared edge lengths `l` (01, 02,
/// 03, 12, 13, 23): the products of the three edges at each corner.
fn scaled_jacobian(l: &[f64; 6], jacobian: f64) -> f64 {
    let corner = [
        l[0] * l[1] * l[2], // p0: 01, 02, 03
        l[0] * l[3] * l[4], // p1: 01, 12, 13
        l[1] * l[3] * l[5], // p2: 02, 12, 23
        l[2] * l[4] * l[5], // p3: 03, 13, 23
    ];
    let max_product = corner
        .iter()
        .copied()
        .fold(0.0, f64::max)
        .sqrt()
        .max(jacobian.abs());
    if max_product > f64::MIN_POSITIVE {
        std::f64::consts::SQRT_2 * jacobian / max_product
    } else {
        0.0
    }
}

/// Circumradius over shortest edge, from the edges `[a, b, c]` at p0 and the
/// squared edge lengths `l`. The circumcentre relative to p0 is
/// (|a|^2 (b x c) + |b|^2 (c x a) + |c|^2 (a x b)) / (2 a.(b x c)).
fn radius_edge_ratio([a, b, c]: [[f64; 3]; 3], l: &[f64; 6], jacobian: f64) -> f64 {
    let shortest = l.iter().copied().fold(f64::INFINITY, f64::min).sqrt();
    if jacobian != 0.0 && shortest > 0.0 {
        let (bc, ca, ab) = (cross(b, c), cross(c, a), cross(a, b));
        let (na, nb, nc) = (norm2(a), norm2(b), norm2(c));
        let centre = [
            (na * bc[0] + nb * ca[0] + nc * ab[0]) / (2.0 * jacobian),
            (na * bc[1] + nb * ca[1] + nc * ab[1]) / (2.0 * jacobian),
            (na * bc[2] + nb * ca[2] + nc * ab[2]) / (2.0 * jacobian),
        ];
        norm2(centre).sqrt() / shortest
    } else {
        f64::INFINITY
    }
}

/// Smallest of the six dihedral angles, in degrees. The angle at edge (i, j)
/// is the angle between the other two corners k, l seen along the edge, i.e.
/// between their components perpendicular to it.
pub(crate) fn min_dihedral_deg(p: &[[f64; 3]; 4]) -> f64 {
    let edges = [
        (0, 1, 2, 3),
        (0, 2, 1, 3),
        (0, 3, 1, 2),
        (1, 2, 0, 3),
        (1, 3, 0, 2),
        (2, 3, 0, 1),
    ];
    edges
        .iter()
        .map(|&(i, j, k, m)| crate::base::geom::dihedral_deg(p[i], p[j], p[k], p[m]))
        .fold(f64::INFINITY, f64::min)
}

/// Minimum, mean and maximum of one metric (NaN when there are no
/// tetrahedra; serialised as `null`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Range {
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub min: f64,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub mean: f64,
    #[serde(deserialize_with = "crate::base::json::f64_or_null")]
    pub max: f64,
}

/// Quality summary of a tetrahedral mesh.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct QualityStats {
    pub tets: usize,
    pub signed_volume: Range,
    pub scaled_jacobian: Range,
    /// Infinite for flat tetrahedra (`null` in JSON).
    pub radius_edge_ratio: Range,
    pub min_dihedral_deg: Range,
    /// Tetrahedra with signed volume <= 0 (solvers abort on these).
    pub non_positive_volumes: usize,
}

struct Acc {
    min: f64,
    max: f64,
    sum: f64,
}

impl Acc {
    fn new() -> Acc {
        Acc {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sum: 0.0,
        }
    }
    fn add(&mut self, v: f64) {
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum += v;
    }
    fn range(&self, n: usize) -> Range {
        if n == 0 {
            Range {
                min: f64::NAN,
                mean: f64::NAN,
                max: f64::NAN,
            }
        } else {
            Range {
                min: self.min,
                mean: self.sum / n as f64,
                max: self.max,
            }
        }
    }
}

/// Quality of every tetrahedron, summarised. Panics if a corner index is
/// out of range for `vertices`.
pub fn quality_stats(vertices: &[[f64; 3]], tets: &[[u32; 4]]) -> QualityStats {
    let (mut v, mut sj, mut re, mut dh) = (Acc::new(), Acc::new(), Acc::new(), Acc::new());
    let mut non_positive = 0;
    for t in tets {
        let q = tet_quality(t.map(|k| vertices[k as usize]));
        v.add(q.signed_volume);
        sj.add(q.scaled_jacobian);
        re.add(q.radius_edge_ratio);
        dh.add(q.min_dihedral_deg);
        if q.signed_volume <= 0.0 {
            non_positive += 1;
        }
    }
    let n = tets.len();
    QualityStats {
        tets: n,
        signed_volume: v.range(n),
        scaled_jacobian: sj.range(n),
        radius_edge_ratio: re.range(n),
        min_dihedral_deg: dh.range(n),
        non_positive_volumes: non_positive,
    }
}
