//! A simple body around the heart, so that a synthetic image shows a heart
//! in a chest and not one floating in air: a thorax (an elliptic cylinder
//! along the world's superior axis) with skin fat and a muscular wall, two
//! lungs, a spine and a sternum, placed from the heart's own position and
//! size in the map's RAS+ world frame (+x patient right, +y anterior).
//!
//! The layout, in units of the heart's size (`scale` 1 for an adult heart
//! about 120 mm across, [`REFERENCE_HEART_MM`]):
//! - the midline lies 20 mm to the patient's right of the heart's centre
//!   (the heart sits left of the midline);
//! - the sternum's back is 6 mm in front of the heart's most anterior point,
//!   12 mm thick and 30 mm wide; the skin is 15 mm in front of it;
//! - the vertebral body (36 mm across) is 12 mm behind the heart's most
//!   posterior point, on the midline; the skin is 60 mm behind it;
//! - the thorax is 280 mm wide, its cross-section a superellipse; 8 mm of subcutaneous fat and 10 mm of
//!   muscle line it;
//! - inside, the heart's surface carries 2.5 mm of epicardial fat; fat and
//!   soft tissue of the mediastinum fill the 5 mm around that and a 50 mm
//!   wide ellipse on the midline between sternum and spine; below the
//!   diaphragm (5 mm under the heart's lowest point) liver and abdomen are
//!   soft tissue; lungs fill the rest.
//!
//! Bones keep at least 6 mm (scaled) from every heart structure, so that
//! blur never mixes bone and contrast.

use rayon::prelude::*;

use super::tissue::Tissue;
use crate::base::anatomy::Structure;
use crate::labelmap::distance::signed_distance;
use crate::labelmap::LabelMap;

/// Heart extent (mm, largest axis of the foreground box) of scale 1.
pub const REFERENCE_HEART_MM: f64 = 120.0;
/// Epicardial fat thickness on the heart's surface (mm, not scaled: a layer).
const EPICARDIAL_MM: f64 = 2.5;
/// Exponent of the body's superelliptic cross-section.
const BODY_EXPONENT: f64 = 2.5;
/// Thickness of the cortical shell of a bone (mm).
const CORTEX_MM: f64 = 2.0;

/// Where the body's parts lie (world mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    pub scale: f64,
    /// x of the midline, y of the body ellipse's centre.
    pub midline_x: f64,
    pub centre_y: f64,
    /// Semi-axes of the body ellipse (x, y).
    pub half_width: f64,
    pub half_depth: f64,
    /// Sternum: y of its back face, thickness, half width.
    pub sternum_back_y: f64,
    pub sternum_thickness: f64,
    pub sternum_half_width: f64,
    /// Vertebral body: centre y and radius (a cylinder along z).
    pub spine_y: f64,
    pub spine_radius: f64,
    /// z of the diaphragm: below it the liver and abdomen replace the lungs.
    pub diaphragm_z: f64,
}

/// The layout for a heart with foreground box `lo..hi` and centroid `c`.
pub fn layout(lo: [f64; 3], hi: [f64; 3], c: [f64; 3]) -> Layout {
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let s = (extent / REFERENCE_HEART_MM).clamp(0.3, 1.6);
    let sternum_back_y = hi[1] + 6.0 * s;
    let sternum_thickness = 12.0 * s;
    let front = sternum_back_y + sternum_thickness + 15.0 * s;
    let spine_radius = 18.0 * s;
    let spine_y = lo[1] - 12.0 * s - spine_radius;
    let back = spine_y - spine_radius - 60.0 * s;
    Layout {
        scale: s,
        midline_x: c[0] + 20.0 * s,
        centre_y: 0.5 * (front + back),
        half_width: 140.0 * s,
        half_depth: 0.5 * (front - back),
        sternum_back_y,
        sternum_thickness,
        sternum_half_width: 15.0 * s,
        spine_y,
        spine_radius,
        diaphragm_z: lo[2] + 5.0 * s,
    }
}

impl Layout {
    /// Depth (mm) of the point `(x, y)` inside the body's cross-section, a
    /// superellipse of exponent [`BODY_EXPONENT`] (a chest is flatter than an
    /// ellipse), measured along its scaled radius: negative outside.
    fn depth(&self, x: f64, y: f64) -> f64 {
        let u = ((x - self.midline_x) / self.half_width).abs();
        let v = ((y - self.centre_y) / self.half_depth).abs();
        let r = (u.powf(BODY_EXPONENT) + v.powf(BODY_EXPONENT)).powf(1.0 / BODY_EXPONENT);
        (1.0 - r) * self.half_width.min(self.half_depth)
    }

    /// The tissue of bone at `(x, y)`, if any: the sternum bar or the
    /// vertebral body, cortical within [`CORTEX_MM`] of their surface.
    fn bone(&self, x: f64, y: f64) -> Option<Tissue> {
        let dx = (x - self.midline_x).abs();
        let into_sternum = (self.sternum_half_width - dx)
            .min(y - self.sternum_back_y)
            .min(self.sternum_back_y + self.sternum_thickness - y);
        let into_spine = self.spine_radius - (dx * dx + (y - self.spine_y).powi(2)).sqrt();
        let inside = into_sternum.max(into_spine);
        match inside {
            d if d < 0.0 => None,
            d if d < CORTEX_MM => Some(Tissue::CorticalBone),
            _ => Some(Tissue::CancellousBone),
        }
    }

    /// Inside the mediastinum between sternum and spine: an ellipse 50 mm
    /// wide (scaled) spanning the gap between the two bones.
    fn in_mediastinum(&self, x: f64, y: f64) -> bool {
        let (front, back) = (self.sternum_back_y, self.spine_y + self.spine_radius);
        let u = (x - self.midline_x) / (25.0 * self.scale);
        let v = (y - 0.5 * (front + back)) / (0.5 * (front - back));
        u * u + v * v < 1.0
    }

    /// The body tissue at `(x, y, z)` at distance `d_heart` (mm) from the heart.
    pub fn tissue(&self, [x, y, z]: [f64; 3], d_heart: f64) -> Tissue {
        let s = self.scale;
        let depth = self.depth(x, y);
        if depth < 0.0 {
            return Tissue::Air;
        }
        if depth < 8.0 * s {
            return Tissue::Fat;
        }
        if let Some(b) = self.bone(x, y) {
            return b;
        }
        if depth < 18.0 * s {
            return Tissue::SoftTissue;
        }
        if d_heart <= EPICARDIAL_MM {
            return Tissue::EpicardialFat;
        }
        if d_heart <= EPICARDIAL_MM + 5.0 * s || self.in_mediastinum(x, y) {
            return Tissue::Fat;
        }
        if z < self.diaphragm_z {
            return Tissue::SoftTissue;
        }
        Tissue::Lung
    }
}

/// The foreground's world box (voxel centres) and centroid; `None` when
/// the map has no foreground.
fn heart_box(map: &LabelMap) -> Option<([f64; 3], [f64; 3], [f64; 3])> {
    let [nx, ny, _] = map.dims;
    let (mut lo, mut hi, mut sum, mut n) =
        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3], [0.0; 3], 0u64);
    for (v, _) in map.data.iter().enumerate().filter(|(_, &l)| l != 0) {
        let w = map.world([
            (v % nx) as f64,
            ((v / nx) % ny) as f64,
            (v / (nx * ny)) as f64,
        ]);
        for a in 0..3 {
            lo[a] = lo[a].min(w[a]);
            hi[a] = hi[a].max(w[a]);
            sum[a] += w[a];
        }
        n += 1;
    }
    (n > 0).then(|| (lo, hi, sum.map(|x| x / n as f64)))
}

/// Tissue codes ([`Tissue::code`]) of every voxel of `map`: its structures,
/// and the body around them. `None` when the map has no foreground.
pub fn tissue_map(map: &LabelMap) -> Option<(Vec<u8>, Layout)> {
    let (lo, hi, c) = heart_box(map)?;
    let body = layout(lo, hi, c);
    // Distance to the heart: the signed distance of a one-structure map.
    let mut heart = map.clone();
    heart.data.iter_mut().for_each(|l| *l = u8::from(*l != 0));
    let d_heart = signed_distance(&heart, Structure::from_label(1).expect("label 1"));
    let [nx, ny, _] = map.dims;
    let codes = map
        .data
        .par_iter()
        .enumerate()
        .map(|(v, &l)| match Tissue::of_label(l) {
            Some(t) => t.code(),
            None => {
                let w = map.world([
                    (v % nx) as f64,
                    ((v / nx) % ny) as f64,
                    (v / (nx * ny)) as f64,
                ]);
                body.tissue(w, d_heart[v] as f64).code()
            }
        })
        .collect();
    Some((codes, body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_puts_bones_clear_of_the_heart() {
        let (lo, hi) = ([-50.0, -60.0, -50.0], [70.0, 50.0, 60.0]);
        let l = layout(lo, hi, [10.0, -5.0, 5.0]);
        assert!(l.sternum_back_y > hi[1]);
        assert!(l.spine_y + l.spine_radius < lo[1]);
        // The heart's box lies inside the body, its centre deep inside.
        for x in [lo[0], hi[0]] {
            for y in [lo[1], hi[1]] {
                assert!(l.depth(x, y) > 0.0, "({x}, {y})");
            }
        }
        assert!(l.depth(10.0, -5.0) > 50.0);
        let at = |x: f64, y: f64| [x, y, 0.0];
        let (mx, cy) = (l.midline_x, l.centre_y);
        assert_eq!(l.tissue(at(mx, l.spine_y), 100.0), Tissue::CancellousBone);
        assert_eq!(l.tissue(at(mx + 500.0, 0.0), 100.0), Tissue::Air);
        assert_eq!(l.tissue(at(hi[0], 0.0), 1.0), Tissue::EpicardialFat);
        assert_eq!(l.tissue(at(mx - 110.0, cy), 60.0), Tissue::Lung);
        // Below the heart, the liver and abdomen.
        let below = [mx - 110.0, cy, lo[2] - 20.0];
        assert_eq!(l.tissue(below, 60.0), Tissue::SoftTissue);
    }
}
