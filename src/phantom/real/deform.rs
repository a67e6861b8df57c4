//! The shape variation of the real style: a smooth random diffeomorphism
//! composed with a similarity (size and rotation).
//!
//! A subject point `y` (phantom grid, mm) comes from the base point
//! `S^-1(phi^-1(y))`, where `S(b) = s R (b - c)` puts the base heart's centre
//! `c` at the grid's centre and `phi = exp(v)` is the flow of a stationary
//! velocity field `v`. The inverse is `exp(-v)`, computed by scaling and
//! squaring on a coarse grid, so the map is smooth and invertible by
//! construction: structures cannot tear, and they fold only if `v` is rough,
//! which its Gaussian smoothness and bounded amplitude rule out.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

type V3 = Vector3<f64>;

/// Spacing (mm) of the grid the velocity field lives on.
const FIELD_SPACING_MM: f64 = 5.0;
/// Squarings: the field is divided by 2^7 before being composed with itself.
const SQUARINGS: usize = 7;

/// What one subject's deformation was drawn as (for the record).
#[derive(Clone, Debug, Serialize)]
pub struct DeformParams {
    /// Uniform size factor.
    pub scale: f64,
    /// Rotation about the world x, y and z axes (degrees, applied x first).
    pub rotation_deg: [f64; 3],
    /// Largest displacement of the velocity field (mm).
    pub amplitude_mm: f64,
    /// Gaussian correlation length of the velocity field (mm).
    pub correlation_mm: f64,
    /// Seed of the field's white noise.
    pub field_seed: u64,
    /// Half edge (mm) of the cube the field covers, centred on the grid.
    pub half_extent_mm: f64,
    /// Structures grown or shrunk about their centres (the population's
    /// variation; none in the narrow one).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub local_scales: Vec<LocalScale>,
}

/// A size change about a point: the velocity `ln(factor) (x - c)` weighted
/// by a Gaussian of `radius_mm`, whose flow scales by `factor` at `c` and
/// fades out beyond the radius, so that neighbours move aside instead of
/// overlapping.
#[derive(Clone, Debug, Serialize)]
pub struct LocalScale {
    pub structure: String,
    /// Centre (mm, in the frame the velocity field lives in: the base's
    /// centre at the origin, after size and rotation).
    pub centre_mm: [f64; 3],
    pub radius_mm: f64,
    /// Linear size factor at the centre.
    pub factor: f64,
}

impl LocalScale {
    fn velocity(&self, x: V3) -> V3 {
        let d = x - V3::from(self.centre_mm);
        let w = (-d.norm_squared() / (2.0 * self.radius_mm * self.radius_mm)).exp();
        d * (self.factor.ln() * w)
    }
}

/// A displacement field on a regular grid, trilinearly interpolated
/// (clamped at the border).
struct Field {
    origin: f64,
    n: usize,
    u: Vec<V3>,
}

impl Field {
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n * (j + self.n * k)
    }

    fn node(&self, i: usize, j: usize, k: usize) -> V3 {
        V3::new(i as f64, j as f64, k as f64) * FIELD_SPACING_MM + V3::repeat(self.origin)
    }

    fn at(&self, p: V3) -> V3 {
        let last = (self.n - 1) as f64;
        let f = p.map(|x| ((x - self.origin) / FIELD_SPACING_MM).clamp(0.0, last - 1e-9));
        let i = f.map(|x| x.floor() as usize);
        let t = f - i.map(|x| x as f64);
        let mut out = V3::zeros();
        for c in 0..8 {
            let d = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
            let w: f64 = (0..3)
                .map(|a| if d[a] == 1 { t[a] } else { 1.0 - t[a] })
                .product();
            out += self.u[self.index(i[0] + d[0], i[1] + d[1], i[2] + d[2])] * w;
        }
        out
    }
}

/// The map from a phantom grid point to its base point.
pub struct Deformation {
    inverse: Field,
    scale: f64,
    rotation: Matrix3<f64>,
    base_centre: V3,
}

impl Deformation {
    pub fn new(p: &DeformParams, base_centre: V3) -> Deformation {
        let velocity = random_velocity(p);
        Deformation {
            inverse: exponential(velocity, -1.0),
            scale: p.scale,
            rotation: rotation(p.rotation_deg),
            base_centre,
        }
    }

    /// The base point (mm) that lands on grid point `y` (mm).
    pub fn to_base(&self, y: V3) -> V3 {
        let q = y + self.inverse.at(y);
        self.base_centre + self.rotation.transpose() * q / self.scale
    }
}

pub(super) fn rotation(deg: [f64; 3]) -> Matrix3<f64> {
    let [x, y, z] = deg.map(f64::to_radians);
    *(Rotation3::from_axis_angle(&V3::z_axis(), z)
        * Rotation3::from_axis_angle(&V3::y_axis(), y)
        * Rotation3::from_axis_angle(&V3::x_axis(), x))
    .matrix()
}

/// White noise smoothed by a Gaussian of the correlation length, scaled so
/// that its largest vector has the drawn amplitude.
fn random_velocity(p: &DeformParams) -> Field {
    let n = (2.0 * p.half_extent_mm / FIELD_SPACING_MM).ceil() as usize + 1;
    let dims = [n; 3];
    let mut rng = ChaCha8Rng::seed_from_u64(p.field_seed);
    let sigma = p.correlation_mm / FIELD_SPACING_MM;
    let comps: Vec<Vec<f32>> = (0..3)
        .map(|_| {
            let mut c: Vec<f32> = (0..n * n * n)
                .map(|_| rng.sample::<f64, _>(StandardNormal) as f32)
                .collect();
            crate::labelmap::blur::gaussian_blur(&mut c, dims, [sigma; 3]);
            c
        })
        .collect();
    let mut u: Vec<V3> = (0..n * n * n)
        .map(|v| V3::new(comps[0][v] as f64, comps[1][v] as f64, comps[2][v] as f64))
        .collect();
    let largest = u.iter().map(|x| x.norm()).fold(0.0, f64::max);
    if largest > 0.0 {
        u.iter_mut().for_each(|x| *x *= p.amplitude_mm / largest);
    }
    let mut field = Field {
        origin: -p.half_extent_mm,
        n,
        u,
    };
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let (idx, x) = (field.index(i, j, k), field.node(i, j, k));
                field.u[idx] += p.local_scales.iter().map(|l| l.velocity(x)).sum::<V3>();
            }
        }
    }
    field
}

/// The displacement of `exp(sign * v)` by scaling and squaring:
/// `u <- u + u(x + u)`, starting from `sign * v / 2^SQUARINGS`.
fn exponential(mut v: Field, sign: f64) -> Field {
    let step = sign / (1u32 << SQUARINGS) as f64;
    v.u.iter_mut().for_each(|x| *x *= step);
    let n = v.n;
    for _ in 0..SQUARINGS {
        let mut next = v.u.clone();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let idx = v.index(i, j, k);
                    let x = v.node(i, j, k);
                    next[idx] = v.u[idx] + v.at(x + v.u[idx]);
                }
            }
        }
        v.u = next;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(amplitude_mm: f64) -> DeformParams {
        DeformParams {
            scale: 1.0,
            rotation_deg: [0.0; 3],
            amplitude_mm,
            correlation_mm: 20.0,
            field_seed: 7,
            half_extent_mm: 40.0,
            local_scales: Vec::new(),
        }
    }

    /// exp(v) after exp(-v) is the identity to within interpolation error.
    #[test]
    fn the_inverse_undoes_the_forward_map() {
        let p = params(6.0);
        let fwd = exponential(random_velocity(&p), 1.0);
        let inv = exponential(random_velocity(&p), -1.0);
        let mut worst: f64 = 0.0;
        for q in [
            V3::new(3.0, -7.0, 11.0),
            V3::new(-20.0, 15.0, 0.5),
            V3::zeros(),
        ] {
            let y = q + fwd.at(q);
            let back = y + inv.at(y);
            worst = worst.max((back - q).norm());
        }
        assert!(worst < 0.05, "round trip error {worst} mm");
        let moved = fwd.at(V3::zeros()).norm();
        assert!(
            moved > 0.1 && moved <= 6.0 + 1e-9,
            "displacement {moved} mm"
        );
    }

    /// A local scale of 1.2 maps a point 1 mm from its centre 1.2 mm out
    /// (the flow of a linear field is exact near the centre).
    #[test]
    fn a_local_scale_scales_about_its_centre() {
        let mut p = params(0.0);
        p.local_scales = vec![LocalScale {
            structure: "LV".into(),
            centre_mm: [5.0, 0.0, 0.0],
            radius_mm: 20.0,
            factor: 1.2,
        }];
        let fwd = exponential(random_velocity(&p), 1.0);
        let q = V3::new(6.0, 0.0, 0.0);
        let moved = q + fwd.at(q) - V3::new(5.0, 0.0, 0.0);
        assert!((moved.x - 1.2).abs() < 0.02, "{moved}");
    }

    #[test]
    fn size_and_rotation_map_the_grid_centre_to_the_base_centre() {
        let mut p = params(0.0);
        p.scale = 1.1;
        p.rotation_deg = [0.0, 0.0, 90.0];
        let d = Deformation::new(&p, V3::new(10.0, 20.0, 30.0));
        assert!((d.to_base(V3::zeros()) - V3::new(10.0, 20.0, 30.0)).norm() < 1e-9);
        // +x on the grid comes from -y... rotated back: R^T x = (0, -1, 0).
        let b = d.to_base(V3::new(11.0, 0.0, 0.0)) - V3::new(10.0, 20.0, 30.0);
        assert!((b - V3::new(0.0, -10.0, 0.0)).norm() < 1e-9, "{b}");
    }
}
