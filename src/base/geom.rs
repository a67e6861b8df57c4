//! Small vector maths on `[f64; 3]` points and vectors, shared by the mesh
//! checks, TetGen quality, the renderer and the STL writer.
//!
//! Each operation is written out component by component in one fixed order
//! (no fused multiply-add, no reassociation), so every caller gets
//! bit-identical results wherever it computes the same expression.

/// `a - b`.
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a + b`.
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a . b`, summed x, y, z from the left.
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a x b`.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// `|a|^2`.
pub fn norm2(a: [f64; 3]) -> f64 {
    dot(a, a)
}

/// `|a|`.
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `None` when `|a|` is zero or not finite.
pub fn normalize(a: [f64; 3]) -> Option<[f64; 3]> {
    let n = norm(a);
    (n > 0.0 && n.is_finite()).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

/// The dihedral angle of the tetrahedron `abcd` at its edge `ab`, in
/// degrees: the angle between `c` and `d` seen along the edge, i.e. between
/// their components perpendicular to it (0 for a degenerate edge or corner).
pub fn dihedral_deg(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> f64 {
    let e = sub(b, a);
    let ee = norm2(e);
    let perp = |q: [f64; 3]| {
        let v = sub(q, a);
        if ee > 0.0 {
            let s = dot(v, e) / ee;
            [v[0] - s * e[0], v[1] - s * e[1], v[2] - s * e[2]]
        } else {
            v
        }
    };
    let (u, w) = (perp(c), perp(d));
    if ee > 0.0 && norm2(u) > 0.0 && norm2(w) > 0.0 {
        // atan2 of |u x w| and u.w is accurate for angles near 0 and pi.
        norm2(cross(u, w)).sqrt().atan2(dot(u, w)).to_degrees()
    } else {
        0.0
    }
}

/// Area of the triangle `abc`.
pub fn triangle_area(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    0.5 * norm(cross(sub(b, a), sub(c, a)))
}

/// Points bucketed on a uniform grid, for "is any point within r of p"
/// queries with r up to the cell size.
pub struct PointGrid {
    cell: f64,
    buckets: std::collections::HashMap<[i64; 3], Vec<[f64; 3]>>,
}

impl PointGrid {
    /// `points` bucketed in cubes of side `cell` (mm, > 0).
    pub fn new(points: Vec<[f64; 3]>, cell: f64) -> PointGrid {
        let mut buckets: std::collections::HashMap<[i64; 3], Vec<[f64; 3]>> = Default::default();
        for p in points {
            buckets.entry(Self::key(p, cell)).or_default().push(p);
        }
        PointGrid { cell, buckets }
    }

    fn key(p: [f64; 3], cell: f64) -> [i64; 3] {
        p.map(|x| (x / cell).floor() as i64)
    }

    /// Whether a point lies within `r` (at most the cell size) of `p`.
    pub fn any_within(&self, p: [f64; 3], r: f64) -> bool {
        debug_assert!(r <= self.cell);
        let k = Self::key(p, self.cell);
        let r2 = r * r;
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    self.buckets
                        .get(&[k[0] + dx, k[1] + dy, k[2] + dz])
                        .is_some_and(|b| b.iter().any(|q| norm2(sub(p, *q)) <= r2))
                })
            })
        })
    }
}
