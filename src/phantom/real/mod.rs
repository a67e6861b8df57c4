//! The real-anatomy phantom style: every subject is the same real normal
//! heart (a CT segmentation, [`base`]) under its own smooth random
//! deformation ([`deform`]), with its defects cut into the real geometry
//! ([`surgery`], [`arteries`]).
//!
//! A draw is rejected and redrawn, and counted in the subject's record,
//! when the deformation makes two structures touch that must not (a
//! merge), changes a structure's volume by more than
//! [`MAX_VOLUME_CHANGE`], or leaves no room for a defect.

pub mod arteries;
pub mod base;
pub mod deform;
pub mod population;
pub mod surgery;
pub mod vessels;
pub mod voxels;

use std::collections::BTreeMap;
use std::path::PathBuf;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::base::anatomy::{Diagnosis, LabelConvention, Structure};
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::labelmap::LabelMap;
pub use base::Base;
use deform::{DeformParams, Deformation};
pub use surgery::VsdSite;

use surgery::{DefectParams, Refusal};

/// Largest relative difference of a structure's volume from the real
/// heart's (the base as given) that a deformed heart may have before its
/// defects are cut: normal subjects stay within 10 % of the real heart.
pub const MAX_VOLUME_CHANGE: f64 = 0.10;
/// Draws tried per subject before the type is refused.
pub const MAX_DRAWS: usize = 25;

/// Smallest grid edge (mm) a real-style heart fits in: the base heart's
/// 140 mm across, at its largest size and turned.
pub const MIN_GRID_MM: f64 = 150.0;
/// Coarsest voxel (mm) at which the real style's defects (4 mm openings and
/// up) keep their contacts.
pub const MAX_SPACING_MM: f64 = 2.5;

/// Checks that a grid of `dims` voxels of `spacing` mm can hold a
/// real-style heart and resolve its defects.
pub fn check_grid(dims: [usize; 3], spacing: f64) -> Result<()> {
    let edge = dims.iter().min().copied().unwrap_or(0) as f64 * spacing;
    if edge < MIN_GRID_MM {
        return Err(Error::Invalid(format!(
            "a real-style phantom needs a grid at least {MIN_GRID_MM} mm across (`size` x `spacing`); {dims:?} voxels of {spacing} mm are {edge} mm (use `style` ellipsoid for small grids)"
        )));
    }
    if spacing > MAX_SPACING_MM {
        return Err(Error::Invalid(format!(
            "a real-style phantom needs voxels of at most {MAX_SPACING_MM} mm (`spacing` {spacing}); its septal defects would not show"
        )));
    }
    Ok(())
}

/// Which base anatomy a real-style cohort deforms.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum BaseChoice {
    /// The shipped real CT heart.
    #[default]
    Shipped,
    /// A user's normal whole-heart segmentation.
    File(PathBuf, LabelConvention),
}

impl BaseChoice {
    /// Loads (the shipped one once per process) and prepares the base.
    pub fn load(&self) -> Result<BaseRef> {
        match self {
            BaseChoice::Shipped => Ok(BaseRef::Shipped(base::shipped()?)),
            BaseChoice::File(path, convention) => Ok(BaseRef::Owned(Box::new(base::from_file(
                path,
                *convention,
            )?))),
        }
    }
}

/// A prepared base, shared or owned.
pub enum BaseRef {
    Shipped(&'static Base),
    Owned(Box<Base>),
}

impl std::ops::Deref for BaseRef {
    type Target = Base;
    fn deref(&self) -> &Base {
        match self {
            BaseRef::Shipped(b) => b,
            BaseRef::Owned(b) => b,
        }
    }
}

/// How many draws of a subject were rejected, and why.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Redraws {
    /// Structures that must not touch came into contact.
    pub merged: usize,
    /// A structure's volume changed by more than [`MAX_VOLUME_CHANGE`].
    pub volume: usize,
    /// A defect could not be cut, or the result did not read as its type.
    pub defect: usize,
    /// The myocardium came out with more handles (holes through a wall)
    /// than the base's.
    pub wall: usize,
    /// The reason of each rejected draw, in order.
    pub reasons: Vec<String>,
}

/// Everything that defines one real-style subject.
#[derive(Clone, Debug, Serialize)]
pub struct RealParams {
    pub diagnosis: String,
    /// The base anatomy (file).
    pub base: String,
    pub deformation: DeformParams,
    /// Growth (mm, negative: shrinkage) of each structure's surface.
    pub dilation_mm: BTreeMap<String, f64>,
    pub defects: DefectParams,
    /// The septa left unlabelled, when the subject is labelled as clinical
    /// label sets do.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clinical_labels: Option<ClinicalLabels>,
    /// The vessel ends the labels stop short of the base's, when the
    /// subject is drawn with trimmed vessels ([`vessels`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vessel_ends: Option<Vec<vessels::Trim>>,
    pub redrawn: Redraws,
}

/// How a subject's walls were left unlabelled (`messy::unlabel_septum`):
/// the gaps between the pools up to `gap_mm` painted into them but for a
/// one-voxel line, broken over `break_mm` where the gap was thinnest. The
/// atrial septum's gap reaches past the phantoms' 4 mm septum (8-12 mm),
/// so that the line runs on around the break, as labellers draw it; the
/// RV wall's stops at 4-6 mm (further, the paint would reach the LV).
#[derive(Clone, Debug, Serialize)]
pub struct ClinicalLabels {
    /// The pool pairs whose wall was unlabelled (`LA|RA`, `Ao|RV`), each
    /// with its gap (mm).
    pub walls: Vec<(String, f64)>,
    pub break_mm: f64,
}

impl ClinicalLabels {
    /// Drawn for a subject of type `d`: the atrial septum only without an ASD.
    fn draw(d: &Diagnosis, rng: &mut ChaCha8Rng) -> ClinicalLabels {
        let atrial = rng.gen_range(8.0..12.0);
        let mut walls = vec![("Ao|RV".to_string(), rng.gen_range(4.0..6.0))];
        if !d.has(crate::base::anatomy::Defect::ASD) {
            walls.insert(0, ("LA|RA".to_string(), atrial));
        }
        ClinicalLabels {
            walls,
            break_mm: rng.gen_range(1.5..4.0),
        }
    }

    /// The map with those walls unlabelled.
    fn apply(&self, map: &LabelMap) -> LabelMap {
        let mut out = map.clone();
        for (w, gap_mm) in &self.walls {
            let (a, b) = if w == "LA|RA" {
                (Structure::LA, Structure::RA)
            } else {
                (Structure::Ao, Structure::RV)
            };
            out = crate::labelmap::messy::unlabel_septum(&out, a, b, *gap_mm, self.break_mm);
        }
        out
    }
}

/// One draw: the deformation and the defect sizes.
struct Draw {
    deformation: DeformParams,
    dilation: [f64; Structure::COUNT],
    defects: DefectParams,
}

impl Draw {
    fn sample(
        d: &Diagnosis,
        shape: &ShapeOptions,
        half_extent_mm: f64,
        base: &Base,
        rng: &mut ChaCha8Rng,
    ) -> Draw {
        let strength = shape.deformation;
        let mut deformation = DeformParams {
            scale: match shape.variation {
                Variation::Narrow => rng.gen_range(0.97..1.03),
                Variation::Population => population::draw_scale(rng),
            },
            rotation_deg: std::array::from_fn(|_| rng.gen_range(-8.0..8.0) * strength),
            amplitude_mm: rng.gen_range(2.0..7.0) * strength,
            correlation_mm: rng.gen_range(20.0..32.0),
            field_seed: rng.gen(),
            half_extent_mm,
            local_scales: Vec::new(),
        };
        let mut dilation: [f64; Structure::COUNT] =
            std::array::from_fn(|_| rng.gen_range(-0.5..0.5));
        if shape.variation == Variation::Population {
            let r = deform::rotation(deformation.rotation_deg);
            deformation.local_scales =
                population::draw_local_scales(base, deformation.scale, &r, rng);
            dilation[Structure::Myo.index()] =
                rng.gen_range(-population::MYO_OFFSET_MM..population::MYO_OFFSET_MM);
        }
        let defects = DefectParams::draw(d, shape.vsd_site, rng);
        Draw {
            deformation,
            dilation,
            defects,
        }
    }
}

/// Largest [`ShapeOptions::deformation`].
pub const MAX_DEFORMATION: f64 = 5.0;

/// `chdmesh phantom`'s defaults and `scripts/train-default`'s cohort: the
/// population's spread, a quarter of the subjects in a clinical label style
/// (the population candidate model's; the shipped model was trained on
/// [`Variation::Narrow`] without clinical labels).
pub const COHORT_VARIATION: Variation = Variation::Population;
/// See [`COHORT_VARIATION`].
pub const COHORT_CLINICAL_LABELS: f64 = 0.25;
/// Share of the default cohort's subjects with their vessel ends trimmed
/// ([`vessels`]): none yet, so that the population candidate's cohort is
/// rebuilt bit for bit; the next retrain turns it on.
pub const COHORT_TRIMMED_VESSELS: f64 = 0.0;

/// How widely the real style varies the base heart.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Variation {
    /// Every structure's volume within 10 % of the base's (the library's
    /// default, which the tests' small cohorts use).
    #[default]
    Narrow,
    /// Size and proportions spread as in a population of adults
    /// ([`population`], with its references).
    Population,
}

/// The real style's choices besides the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapeOptions {
    pub vsd_site: VsdSite,
    pub variation: Variation,
    /// Share of subjects labelled as clinical label sets do (MM-WHS): no
    /// atrial septum (unless the type has an ASD) and no RV wall beside the
    /// aortic root, the pools painted into contact ([`ClinicalLabels`]).
    pub clinical_labels: f64,
    /// Share of subjects whose vessel ends are trimmed ([`vessels`]).
    pub trimmed_vessels: f64,
    /// Multiplies the random rotation and the velocity field's amplitude
    /// (1: the cohort's own range, 2 and more: strong deformations, to judge
    /// how well a model generalises).
    pub deformation: f64,
}

impl Default for ShapeOptions {
    fn default() -> Self {
        ShapeOptions {
            vsd_site: VsdSite::default(),
            variation: Variation::default(),
            clinical_labels: 0.0,
            trimmed_vessels: 0.0,
            deformation: 1.0,
        }
    }
}

impl ShapeOptions {
    pub fn check(&self) -> Result<()> {
        Error::check_range(
            "clinical_labels",
            self.clinical_labels,
            (0.0, 1.0),
            "a share of subjects",
        )?;
        Error::check_range(
            "trimmed_vessels",
            self.trimmed_vessels,
            (0.0, 1.0),
            "a share of subjects",
        )?;
        Error::check_range(
            "deformation",
            self.deformation,
            (0.0, MAX_DEFORMATION),
            "times the training cohort's strength",
        )
    }
}

/// Why a draw was rejected.
enum Rejection {
    Merged(String),
    Volume(String),
    Defect(Refusal),
    Wall(String),
}

/// Builds subject `index` of type `d`: draws until one passes (at most
/// [`MAX_DRAWS`]), deterministically from (seed, index).
pub fn build_subject(
    d: &Diagnosis,
    seed: u64,
    index: usize,
    grid: ([usize; 3], f64),
    shape: &ShapeOptions,
    base: &Base,
) -> Result<(RealParams, LabelMap)> {
    let mut rng = crate::base::rng::phantom_rng(seed, index);
    let half_extent = grid.0[0].max(grid.0[1]).max(grid.0[2]) as f64 * grid.1 / 2.0 + 10.0;
    let mut redrawn = Redraws::default();
    for _ in 0..MAX_DRAWS {
        let mut draw = Draw::sample(d, shape, half_extent, base, &mut rng);
        match try_build(d, &mut draw, grid, base, shape.variation) {
            Ok(map) => {
                let (map, clinical_labels) =
                    clinical_style(d, map, shape.clinical_labels, &mut rng);
                let (map, vessel_ends) = vessel_style(d, map, shape.trimmed_vessels, seed, index);
                let params = RealParams {
                    diagnosis: d.to_string(),
                    base: base.source.clone(),
                    deformation: draw.deformation,
                    dilation_mm: Structure::ALL
                        .iter()
                        .map(|s| (s.name().to_string(), draw.dilation[s.index()]))
                        .collect(),
                    defects: draw.defects,
                    clinical_labels,
                    vessel_ends,
                    redrawn,
                };
                return Ok((params, map));
            }
            Err(Rejection::Merged(why)) => (redrawn.merged += 1, redrawn.reasons.push(why)).1,
            Err(Rejection::Volume(why)) => (redrawn.volume += 1, redrawn.reasons.push(why)).1,
            Err(Rejection::Defect(why)) => (redrawn.defect += 1, redrawn.reasons.push(why)).1,
            Err(Rejection::Wall(why)) => (redrawn.wall += 1, redrawn.reasons.push(why)).1,
        }
    }
    Err(Error::Invalid(format!(
        "cannot build a real-style {d} phantom (seed {seed}, subject {index}): {MAX_DRAWS} draws rejected: {}",
        redrawn.reasons.join("; ")
    )))
}

fn try_build(
    d: &Diagnosis,
    draw: &mut Draw,
    (dims, spacing): ([usize; 3], f64),
    base: &Base,
    variation: Variation,
) -> std::result::Result<LabelMap, Rejection> {
    let mut map = deformed(base, draw, dims, spacing);
    let reading = diagnose::read_heart(&map);
    if !reading.is(&Diagnosis::NORMAL) {
        return Err(Rejection::Merged(format!(
            "the deformed heart reads as {reading}"
        )));
    }
    super::clean_contacts(&mut map, &surgery::normal_contacts());
    check_volumes(&map, base, variation).map_err(Rejection::Volume)?;
    surgery::operate(&mut map, &mut draw.defects).map_err(Rejection::Defect)?;
    super::clean_contacts(&mut map, &surgery::designed_contacts(d));
    let report = diagnose::analyse(&map, diagnose::DEFAULT_MIN_CONTACT_MM2);
    if !report.is(d) {
        return Err(Rejection::Defect(misread(d, &report)));
    }
    check_walls(&map, &draw.defects, base.myo_genus).map_err(Rejection::Wall)?;
    Ok(map)
}

/// The myocardium has no handle the base's lacks but a muscular VSD's,
/// which muscle rims all round: one more, which closing the VSD
/// ([`wall_genus`]) must undo. A subaortic (perimembranous) VSD lies under
/// the aortic valve, which is its roof, so it is a notch in the septal
/// crest, not a hole.
fn check_walls(
    map: &LabelMap,
    defects: &DefectParams,
    base_genus: u32,
) -> std::result::Result<(), String> {
    let genus = crate::labelmap::topology::genus(map, Structure::Myo.label());
    if genus <= base_genus {
        return Ok(());
    }
    let muscular = defects.overriding.is_none()
        && defects
            .vsd
            .as_ref()
            .is_some_and(|v| v.site == Some(VsdSite::Muscular));
    if muscular && genus == base_genus + 1 && wall_genus(map, defects) <= base_genus {
        return Ok(());
    }
    Err(format!(
        "the myocardium has genus {genus} (the base's: {base_genus}{}): a wall is perforated{}",
        if muscular {
            ", one more for the muscular VSD"
        } else {
            ""
        },
        if defects.vsd.is_some() && !muscular {
            " or the subaortic VSD rimmed by muscle"
        } else {
            ""
        }
    ))
}

/// How far (mm) beyond a VSD's radius [`wall_genus`] closes it.
const VSD_CLOSE_MARGIN_MM: f64 = 1.5;

/// The myocardium's genus with the VSD closed (the LV and RV voxels within
/// its radius and [`VSD_CLOSE_MARGIN_MM`] of its centre made myocardium):
/// a VSD rimmed by muscle is a hole through the septum, one handle (a
/// muscular VSD always is one); any other handle is a perforated wall.
pub fn wall_genus(map: &LabelMap, defects: &DefectParams) -> u32 {
    use crate::labelmap::topology::genus;
    let myo = Structure::Myo.label();
    let vsd = defects.vsd.as_ref();
    let Some((c, r)) = vsd.and_then(|v| Some((v.centre_mm?, v.radius_mm + VSD_CLOSE_MARGIN_MM)))
    else {
        return genus(map, myo);
    };
    let c = voxels::V3::from(c);
    let pools = [Structure::LV.label(), Structure::RV.label()];
    let mut closed = map.clone();
    for v in 0..closed.data.len() {
        if pools.contains(&closed.data[v]) && (voxels::centre(map, v) - c).norm() <= r {
            closed.data[v] = myo;
        }
    }
    genus(&closed, myo)
}

/// With probability `share`, the map labelled as clinical label sets do,
/// kept when it still reads as its type (said on stderr otherwise). No
/// draw is taken at a share of 0, so such cohorts stay as they were.
fn clinical_style(
    d: &Diagnosis,
    map: LabelMap,
    share: f64,
    rng: &mut ChaCha8Rng,
) -> (LabelMap, Option<ClinicalLabels>) {
    if share <= 0.0 || !rng.gen_bool(share.min(1.0)) {
        return (map, None);
    }
    let style = ClinicalLabels::draw(d, rng);
    let styled = style.apply(&map);
    let reading = diagnose::read_heart(&styled);
    if reading.is(d) {
        (styled, Some(style))
    } else {
        eprintln!(
            "warning: a {d} subject with its walls unlabelled ({}) reads as {reading}: kept with its walls labelled",
            style.walls.iter().map(|w| w.0.as_str()).collect::<Vec<_>>().join(", ")
        );
        (map, None)
    }
}

/// With probability `share`, the map with its vessel ends where a
/// labeller might have stopped them ([`vessels::trim_vessel_ends`]),
/// drawn from their own stream so that the subject's other draws are
/// unchanged. A trimmed heart that no longer reads as its type keeps its
/// ends, with a warning.
fn vessel_style(
    d: &Diagnosis,
    map: LabelMap,
    share: f64,
    seed: u64,
    index: usize,
) -> (LabelMap, Option<Vec<vessels::Trim>>) {
    let mut rng = crate::base::rng::step_rng(seed, "vessel-ends", index, 0);
    if share <= 0.0 || !rng.gen_bool(share.min(1.0)) {
        return (map, None);
    }
    let (trimmed, trims) = vessels::trim_vessel_ends(&map, &mut rng);
    let reading = diagnose::read_heart(&trimmed);
    if reading.is(d) {
        (trimmed, Some(trims))
    } else {
        eprintln!("warning: a {d} subject with its vessel ends trimmed reads as {reading}: kept with the base's ends");
        (map, None)
    }
}

/// Why a built subject does not read as its type, with the contacts
/// (mm^2) the rules decided on.
fn misread(d: &Diagnosis, r: &diagnose::TopologyReport) -> String {
    let w = &r.why;
    format!(
        "built as {d}, reads as {} (LV-RV {:.0}, LA-RA {:.0}, Ao-LV {:.0}, Ao-RV {:.0}, PA-LV {:.0}, PA-RV {:.0})",
        r.reading(),
        w.vsd.contact_mm2,
        w.asd.contact_mm2,
        w.aorta.lv.contact_mm2,
        w.aorta.rv.contact_mm2,
        w.pulmonary.lv.contact_mm2,
        w.pulmonary.rv.contact_mm2
    )
}

/// The base sampled through the draw's deformation on the phantom grid
/// (centred on the origin, as the ellipsoid style's).
fn deformed(base: &Base, draw: &Draw, dims: [usize; 3], spacing: f64) -> LabelMap {
    let warp = Deformation::new(&draw.deformation, base.centre);
    super::rasterize_centred(dims, spacing, &|y| {
        base.label_at(warp.to_base(y), &draw.dilation)
    })
}

/// Every structure's volume within [`MAX_VOLUME_CHANGE`] of the real
/// heart's (narrow), or within [`population::MAX_LOG_SDS`] of the
/// population's spread of it.
fn check_volumes(
    map: &LabelMap,
    base: &Base,
    variation: Variation,
) -> std::result::Result<(), String> {
    let voxel_ml = map.voxel_volume() / 1000.0;
    for s in Structure::ALL {
        let v = map.count(s) as f64 * voxel_ml;
        let b = base.volumes_ml[s.index()];
        let off = match variation {
            Variation::Narrow => (v / b - 1.0).abs() > MAX_VOLUME_CHANGE,
            Variation::Population => {
                (v / b).ln().abs() > population::MAX_LOG_SDS * population::log_sd()
            }
        };
        if off {
            return Err(format!(
                "{s} volume {v:.1} mL against the real heart's {b:.1} mL"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Structures grown 6 mm into the 4 mm gaps between pools touch: the
    /// draw is a merge, rejected before any defect is cut.
    #[test]
    fn structures_grown_into_each_other_are_rejected_as_a_merge() {
        let base = base::shipped().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let normal = Diagnosis::NORMAL;
        let mut draw = Draw::sample(&normal, &ShapeOptions::default(), 90.0, base, &mut rng);
        let narrow = Variation::Narrow;
        assert!(try_build(&normal, &mut draw, ([128; 3], 1.25), base, narrow).is_ok());
        draw.dilation = [6.0; Structure::COUNT];
        match try_build(&normal, &mut draw, ([128; 3], 1.25), base, narrow) {
            Err(Rejection::Merged(why)) => assert!(why.contains("reads as"), "{why}"),
            Err(_) => panic!("rejected for another reason"),
            Ok(_) => panic!("a merged heart was accepted"),
        }
    }
}
