//! Solid primitives the phantom heart is built from, in the heart's local
//! design frame (millimetres of a reference adult heart). Only inside tests
//! are needed: the phantom is painted voxel by voxel.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub type V3 = Vector3<f64>;

/// Axis-aligned (in the local frame) ellipsoid.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Ellipsoid {
    pub center: V3,
    pub semi_axes: V3,
}

impl Ellipsoid {
    pub fn new(center: V3, semi_axes: V3) -> Ellipsoid {
        Ellipsoid { center, semi_axes }
    }

    #[inline]
    pub fn contains(&self, p: &V3) -> bool {
        let d = (p - self.center).component_div(&self.semi_axes);
        d.norm_squared() < 1.0
    }

    /// The same ellipsoid grown by `t` mm on every semi-axis (a wall's outer surface).
    pub fn grown(&self, t: f64) -> Ellipsoid {
        Ellipsoid {
            center: self.center,
            semi_axes: self.semi_axes.add_scalar(t),
        }
    }

    pub fn bounds(&self) -> (V3, V3) {
        (self.center - self.semi_axes, self.center + self.semi_axes)
    }
}

/// A tube along a polyline with a radius per point (linear along segments):
/// rounded at interior joints, flat at both ends, so that two tubes meeting
/// end to end share a flat disc (a valve plane) instead of overlapping.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Tube {
    pub points: Vec<V3>,
    pub radii: Vec<f64>,
    #[serde(skip)]
    bounds: Option<(V3, V3)>,
}

impl Tube {
    pub fn new(points: Vec<V3>, radii: Vec<f64>) -> Tube {
        assert!(
            points.len() >= 2 && points.len() == radii.len(),
            "a tube needs >= 2 points, one radius each"
        );
        let mut t = Tube {
            points,
            radii,
            bounds: None,
        };
        t.bounds = Some(t.compute_bounds());
        t
    }

    fn compute_bounds(&self) -> (V3, V3) {
        let mut lo = V3::repeat(f64::INFINITY);
        let mut hi = V3::repeat(f64::NEG_INFINITY);
        for (p, &r) in self.points.iter().zip(&self.radii) {
            lo = lo.inf(&p.add_scalar(-r));
            hi = hi.sup(&p.add_scalar(r));
        }
        (lo, hi)
    }

    pub fn bounds(&self) -> (V3, V3) {
        self.bounds.unwrap_or_else(|| self.compute_bounds())
    }

    pub fn start(&self) -> V3 {
        self.points[0]
    }

    pub fn end(&self) -> V3 {
        self.points[self.points.len() - 1]
    }

    /// Unit direction of the last segment (the outward normal of the end disc).
    pub fn end_direction(&self) -> V3 {
        let n = self.points.len();
        (self.points[n - 1] - self.points[n - 2]).normalize()
    }

    /// Position along the tube in [0, 1] of the segment that contains `p`,
    /// as (segment index, parameter), or None when `p` is outside.
    #[inline]
    pub fn locate(&self, p: &V3) -> Option<(usize, f64)> {
        let (lo, hi) = self.bounds();
        if p.x < lo.x || p.y < lo.y || p.z < lo.z || p.x > hi.x || p.y > hi.y || p.z > hi.z {
            return None;
        }
        let last = self.points.len() - 2;
        for s in 0..=last {
            let a = self.points[s];
            let ab = self.points[s + 1] - a;
            let t_raw = (p - a).dot(&ab) / ab.norm_squared();
            if (s == 0 && t_raw < 0.0) || (s == last && t_raw > 1.0) {
                continue; // beyond a flat end
            }
            let t = t_raw.clamp(0.0, 1.0);
            let r = self.radii[s] + t * (self.radii[s + 1] - self.radii[s]);
            if (p - (a + t * ab)).norm_squared() < r * r {
                return Some((s, t));
            }
        }
        None
    }

    #[inline]
    pub fn contains(&self, p: &V3) -> bool {
        self.locate(p).is_some()
    }
}

/// Straight two-point tube.
pub fn cylinder(a: V3, b: V3, r: f64) -> Tube {
    Tube::new(vec![a, b], vec![r, r])
}
