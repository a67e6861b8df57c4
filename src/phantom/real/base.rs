//! The base anatomy of the real style: one segmented normal heart, cleaned
//! once and held as per-structure signed distance fields that every subject
//! samples through its own deformation.

use std::path::Path;
use std::sync::OnceLock;

use nalgebra::Vector3;

use crate::base::anatomy::{Diagnosis, LabelConvention, Reading, Structure};
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::labelmap::{nifti, resample, Crop, LabelMap};

type V3 = Vector3<f64>;

/// The shipped base: the real CT segmentation at 1.25 mm (see
/// `assets/anatomy/PROVENANCE.md`).
const SHIPPED: &[u8] = include_bytes!("../../../assets/anatomy/wh-1.25mm.nii.gz");
/// How the shipped base is named in messages and records.
pub const SHIPPED_NAME: &str = "assets/anatomy/wh-1.25mm.nii.gz";

/// The vessel openings of the shipped base, by inspection of the
/// segmentation (`scripts/checks/make-real-base`'s map seen from every side): the
/// ascending aorta cut above the root, the two pulmonary branches, both
/// venae cavae and four pulmonary veins (the left atrial appendage is a
/// blind pouch, not an opening). Every real-style phantom keeps them (the
/// surgery re-routes arteries to the same arch and branches, and PuA cuts
/// the trunk, not the branches), so they are the caps
/// [`crate::volume::conforming::caps`] must find on every subject, named as here.
pub const SHIPPED_OPENINGS: [&str; 9] = [
    "Ao_outlet",
    "PA_left",
    "PA_right",
    "SVC",
    "IVC",
    "LSPV",
    "LIPV",
    "RSPV",
    "RIPV",
];

/// Margin (voxels) kept around the heart when the base is cropped.
const CROP_MARGIN: usize = 8;

/// A cleaned normal heart ready to be deformed.
pub struct Base {
    /// The cleaned labels on the cropped base grid (axis-aligned, isotropic).
    pub map: LabelMap,
    /// Signed distance (mm, negative inside) of each structure, in
    /// [`Structure::ALL`] order, on `map`'s grid.
    sdf: [Vec<f32>; Structure::COUNT],
    /// Signed distance of the whole heart (every structure together).
    union: Vec<f32>,
    /// World point (mm) placed at the centre of every phantom grid: the
    /// centre of the heart's bounding box.
    pub centre: V3,
    /// Volume (mL) of each structure of the map as given (resampled, before
    /// cleaning), [`Structure::ALL`] order: the real heart's volumes.
    pub volumes_ml: [f64; Structure::COUNT],
    /// Centre (world mm) of each structure's voxels, and the radius (mm)
    /// of a ball of its volume, [`Structure::ALL`] order: where and how far
    /// the population's size changes act.
    pub centroids: [V3; Structure::COUNT],
    pub radii_mm: [f64; Structure::COUNT],
    /// Where the base came from (file name), for the record.
    pub source: String,
    /// The genus of the cleaned base's myocardium: a subject whose
    /// myocardium has more handles has a perforated wall
    /// ([`crate::labelmap::topology`]), and is drawn again.
    pub myo_genus: u32,
}

/// The shipped base, prepared once per process.
pub fn shipped() -> Result<&'static Base> {
    static BASE: OnceLock<std::result::Result<Base, String>> = OnceLock::new();
    BASE.get_or_init(|| {
        let path = Path::new(SHIPPED_NAME);
        nifti::label_map_from_bytes(path, SHIPPED.to_vec(), LabelConvention::ImageChd)
            .and_then(|m| Base::prepare(m, path))
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| Error::Invalid(e.clone()))
}

/// A user's base map (`--base`): any normal whole-heart segmentation.
pub fn from_file(path: &Path, convention: LabelConvention) -> Result<Base> {
    Base::prepare(nifti::read_label_map(path, convention)?, path)
}

/// Spacing (mm) of the base grid every subject samples.
pub const BASE_SPACING_MM: f64 = 1.25;

impl Base {
    /// Checks that the map is a normal heart with all seven structures,
    /// resamples it to [`BASE_SPACING_MM`], crops it, separates the blood
    /// pools the normal design keeps apart and computes the distance fields.
    ///
    /// The map is diagnosed on its own grid: a clinical label set's
    /// unlabelled septum shows as such only there (resampling erases the
    /// one-voxel line between the pools, and the contact then reads as a
    /// defect). A septal defect that reading leaves uncertain is closed
    /// with the other contacts a normal heart does not have, with a
    /// warning.
    pub fn prepare(map: LabelMap, path: &Path) -> Result<Base> {
        let fail = |why: String| Err(Error::format(path, why));
        let missing: Vec<&str> = Structure::ALL
            .into_iter()
            .filter(|&s| map.count(s) == 0)
            .map(|s| s.name())
            .collect();
        if !missing.is_empty() {
            return fail(format!(
                "a base anatomy needs all seven structures; {} missing",
                missing.join(", ")
            ));
        }
        let reading = diagnose::read_heart(&map);
        match &reading {
            Reading::Heart(d) if *d == Diagnosis::NORMAL => {}
            Reading::Uncertain(d, _) if *d == Diagnosis::NORMAL => eprintln!(
                "warning: {}: the base reads as {reading}; its septa are closed as a normal heart's",
                path.display()
            ),
            _ => return fail(format!("a base anatomy must be a normal heart; it reads as {reading}")),
        }
        let map = if is_base_grid(&map) {
            map
        } else {
            resample::resample_isotropic(&map, BASE_SPACING_MM)
        };
        let crop =
            Crop::around(&map, |l| l != 0, [CROP_MARGIN; 3]).expect("the structures are present");
        let mut map = crop.extract(&map);
        let voxel_ml = map.voxel_volume() / 1000.0;
        let volumes_ml = Structure::ALL.map(|s| map.count(s) as f64 * voxel_ml);
        super::super::clean_contacts(&mut map, &super::surgery::normal_contacts());
        let reading = diagnose::read_heart(&map);
        if !reading.is(&Diagnosis::NORMAL) {
            return fail(format!(
                "a base anatomy must be a normal heart; at {BASE_SPACING_MM} mm, with the contacts a \
                 normal heart does not have separated, it reads as {reading}"
            ));
        }
        let sdf = crate::labelmap::distance::signed_distances(&map);
        let union = super::voxels::signed_distance_of(&map, |l| l != 0);
        let centre = foreground_centre(&map);
        let (centroids, radii_mm) = structure_balls(&map);
        let myo_genus = crate::labelmap::topology::genus(&map, Structure::Myo.label());
        Ok(Base {
            myo_genus,
            map,
            sdf,
            union,
            centre,
            volumes_ml,
            centroids,
            radii_mm,
            source: path.display().to_string(),
        })
    }

    /// The structure at world point `p` (mm) after moving each structure's
    /// surface out by `dilation_mm[s]`: the one whose trilinearly
    /// interpolated signed distance, less its dilation, is smallest; where
    /// two structures meet, that moves their interface and opens no gap.
    /// The point is background when it lies outside the whole heart by
    /// more than that structure's dilation.
    pub fn label_at(&self, p: V3, dilation_mm: &[f64; Structure::COUNT]) -> u8 {
        let Some((corner, w)) = self.cell(p) else {
            return 0;
        };
        let at = |field: &[f32]| -> f64 {
            corner
                .iter()
                .zip(w)
                .map(|(o, wt)| wt * field[*o] as f64)
                .sum()
        };
        let mut best = (0usize, f64::INFINITY);
        for (s, field) in self.sdf.iter().enumerate() {
            let d = at(field) - dilation_mm[s];
            if d < best.1 {
                best = (s, d);
            }
        }
        if at(&self.union) < dilation_mm[best.0] {
            Structure::ALL[best.0].label()
        } else {
            0
        }
    }

    /// The eight voxel indices around `p` and their trilinear weights, or
    /// `None` outside the grid.
    fn cell(&self, p: V3) -> Option<([usize; 8], [f64; 8])> {
        let a = &self.map.affine;
        let mut f = [0.0; 3];
        for ax in 0..3 {
            f[ax] = (p[ax] - a[(ax, 3)]) / a[(ax, ax)];
            if !(f[ax] >= 0.0 && f[ax] < (self.map.dims[ax] - 1) as f64) {
                return None;
            }
        }
        let i = f.map(|x| x.floor() as usize);
        let t = [f[0] - i[0] as f64, f[1] - i[1] as f64, f[2] - i[2] as f64];
        let mut idx = [0usize; 8];
        let mut w = [0.0; 8];
        for c in 0..8 {
            let d = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
            idx[c] = self.map.index(i[0] + d[0], i[1] + d[1], i[2] + d[2]);
            w[c] = (0..3)
                .map(|ax| if d[ax] == 1 { t[ax] } else { 1.0 - t[ax] })
                .product();
        }
        Some((idx, w))
    }
}

/// Whether a map is already on an axis-aligned grid of [`BASE_SPACING_MM`].
fn is_base_grid(map: &LabelMap) -> bool {
    let a = &map.affine;
    (0..3).all(|r| {
        (0..3).all(|c| {
            let want = if r == c { BASE_SPACING_MM } else { 0.0 };
            (a[(r, c)] - want).abs() < 1e-6
        })
    })
}

/// Each structure's centroid (world mm) and the radius (mm) of a ball of
/// its volume.
fn structure_balls(map: &LabelMap) -> ([V3; Structure::COUNT], [f64; Structure::COUNT]) {
    let mut sum = [V3::zeros(); Structure::COUNT];
    let mut count = [0usize; Structure::COUNT];
    for (v, &l) in map.data.iter().enumerate() {
        if let Some(s) = Structure::from_label(l) {
            sum[s.index()] += V3::from(map.voxel_world(v));
            count[s.index()] += 1;
        }
    }
    let voxel = map.voxel_volume();
    (
        std::array::from_fn(|i| sum[i] / count[i].max(1) as f64),
        std::array::from_fn(|i| {
            (3.0 * count[i] as f64 * voxel / (4.0 * std::f64::consts::PI)).cbrt()
        }),
    )
}

/// Centre (world mm) of the bounding box of the labelled voxels.
fn foreground_centre(map: &LabelMap) -> V3 {
    let crop = Crop::around(map, |l| l != 0, [0; 3]).expect("the structures are present");
    let lo = map.world(crop.lo.map(|x| x as f64));
    let hi = map.world(std::array::from_fn(|a| {
        (crop.lo[a] + crop.dims[a] - 1) as f64
    }));
    V3::new(
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (lo[2] + hi[2]) / 2.0,
    )
}
