//! The synthetic CHD phantom cohort: anatomically plausible whole-heart label
//! maps with known ground truth (the embedded default data).
//!
//! A subject is sampled from (cohort seed, subject index) alone, so subjects
//! are independent of each other and of thread scheduling; the same seed gives
//! byte-identical files.

pub mod heart;
pub mod real;
pub mod shapes;

use serde::Serialize;
use std::collections::BTreeSet;
use std::path::Path;

use crate::base::anatomy::{Diagnosis, LabelConvention, Structure};
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::labelmap::dataset::{self, Split};
use crate::labelmap::{nifti, LabelMap};
pub use heart::HeartParams;

/// The ImageCHD composition (sdf4chd-reference.md section 6): 111 subjects.
pub const IMAGECHD_COMPOSITION: [(&str, usize); 14] = [
    ("ASD", 21),
    ("Normal", 18),
    ("VSD", 15),
    ("VSD+PuA", 14),
    ("ASD+VSD", 10),
    ("VSD+ToF", 9),
    ("ASD+VSD+PuA", 6),
    ("VSD+DORV", 4),
    ("ASD+VSD+ToF", 4),
    ("ASD+VSD+TGA", 3),
    ("VSD+TGA", 2),
    ("VSD+DORV+TGA", 2),
    ("ASD+TGA", 2),
    ("ASD+VSD+DORV", 1),
];
/// ImageCHD split sizes (train, validation, test) among its 110 assigned subjects.
pub const IMAGECHD_SPLITS: [(Split, usize); 3] = [
    (Split::Train, 68),
    (Split::Validation, 8),
    (Split::Test, 34),
];

/// How phantoms are drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PhantomStyle {
    /// A real CT heart under smooth random deformations, defects cut into
    /// its geometry ([`real`]).
    #[default]
    Real,
    /// Ellipsoids and tubes ([`heart`]).
    Ellipsoid,
}

/// Grid and cohort options.
#[derive(Clone, Debug)]
pub struct CohortOptions {
    pub style: PhantomStyle,
    /// The real style's base anatomies: subject `i` deforms base
    /// `i mod n` (one base: every subject deforms it).
    pub bases: Vec<real::BaseChoice>,
    /// The real style's VSD site and deformation strength.
    pub shape: real::ShapeOptions,
    pub n: usize,
    /// Types to generate (equal shares); empty for the ImageCHD mix.
    pub types: Vec<Diagnosis>,
    pub seed: u64,
    pub size: usize,
    pub spacing_mm: f64,
    /// Also write a synthetic image of every subject (`images/`), seeded by
    /// this option's seed and the subject's name.
    pub image: Option<crate::synth::SynthOptions>,
}

impl Default for CohortOptions {
    fn default() -> Self {
        CohortOptions {
            style: PhantomStyle::default(),
            bases: vec![real::BaseChoice::default()],
            shape: real::ShapeOptions::default(),
            n: 111,
            types: Vec::new(),
            seed: 0,
            size: 128,
            spacing_mm: 1.25,
            image: None,
        }
    }
}

impl CohortOptions {
    /// The defaults in the ellipsoid style.
    pub fn ellipsoid() -> CohortOptions {
        CohortOptions {
            style: PhantomStyle::Ellipsoid,
            ..CohortOptions::default()
        }
    }

    /// Checks that the grid can hold the style's hearts.
    pub fn check(&self) -> Result<()> {
        if self.style == PhantomStyle::Real {
            if self.bases.is_empty() {
                return Err(Error::Invalid(
                    "a real-style cohort needs a base anatomy".into(),
                ));
            }
            real::check_grid([self.size; 3], self.spacing_mm)?;
            self.shape.check()?;
        }
        Ok(())
    }
}

/// One planned subject.
#[derive(Clone, Debug, Serialize)]
pub struct SubjectPlan {
    pub name: String,
    pub index: usize,
    pub diagnosis: Diagnosis,
    pub split: Split,
}

/// Largest-remainder apportionment of `n` over `weights`, with at least one
/// per class when `n` allows it.
fn apportion(n: usize, weights: &[usize]) -> Vec<usize> {
    let total: usize = weights.iter().sum();
    let floor_min = if n >= weights.len() { 1 } else { 0 };
    let quota: Vec<f64> = weights
        .iter()
        .map(|&w| n as f64 * w as f64 / total as f64)
        .collect();
    let mut out: Vec<usize> = quota
        .iter()
        .map(|q| (q.floor() as usize).max(floor_min))
        .collect();
    // Hand out what is left by largest remainder, or take back from the largest.
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by(|&a, &b| {
        (quota[b] - quota[b].floor())
            .total_cmp(&(quota[a] - quota[a].floor()))
            .then(a.cmp(&b))
    });
    let mut k = 0;
    while out.iter().sum::<usize>() < n {
        out[order[k % order.len()]] += 1;
        k += 1;
    }
    while out.iter().sum::<usize>() > n {
        let (i, _) = out
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
            .unwrap();
        out[i] -= 1;
    }
    out
}

/// The ImageCHD mix as (type, weight) pairs.
pub fn imagechd_mix() -> Vec<(Diagnosis, usize)> {
    IMAGECHD_COMPOSITION
        .iter()
        .map(|(t, n)| (t.parse().expect("composition types parse"), *n))
        .collect()
}

/// The default cohort: the ImageCHD mix scaled to `n` subjects.
pub fn plan_cohort(n: usize) -> Result<Vec<SubjectPlan>> {
    plan_mix(&imagechd_mix(), n)
}

/// A cohort of `n` subjects over `mix` (type, weight), apportioned by
/// weight; each type is split into train/validation/test in ImageCHD's
/// proportions (stratified, so every type with two or more subjects has
/// test cases and every type keeps a training subject).
pub fn plan_mix(mix: &[(Diagnosis, usize)], n: usize) -> Result<Vec<SubjectPlan>> {
    if n == 0 {
        return Err(Error::Invalid(
            "a cohort needs at least one subject (`n`)".into(),
        ));
    }
    for (d, _) in mix {
        heart::check_phantom_type(d)?;
    }
    let counts = apportion(n, &mix.iter().map(|m| m.1).collect::<Vec<_>>());
    let split_weights = IMAGECHD_SPLITS.map(|s| s.1);
    let split_total: usize = split_weights.iter().sum();
    let mut plans = Vec::new();
    for ((diagnosis, _), count) in mix.iter().zip(counts) {
        let share = |w: usize| (count * w) as f64 / split_total as f64;
        let test = if count >= 2 {
            (share(split_weights[2]).round() as usize).max(1)
        } else {
            0
        };
        let val = (share(split_weights[1]).round() as usize).min(count.saturating_sub(test + 1));
        for m in 0..count {
            let split = if m < count - test - val {
                Split::Train
            } else if m < count - test {
                Split::Validation
            } else {
                Split::Test
            };
            let index = plans.len();
            plans.push(SubjectPlan {
                name: format!("phantom_{:04}", index + 1),
                index,
                diagnosis: *diagnosis,
                split,
            });
        }
    }
    Ok(plans)
}

/// Removes every contact the design did not intend: where two structures
/// that must not touch are face neighbours, the voxel of the lower-priority
/// one becomes background. Vessels and chambers drawn as overlapping
/// primitives are thereby separated by at least one voxel, as in real
/// segmentations.
fn separate_unintended_contacts(map: &mut LabelMap, allowed: &BTreeSet<(u8, u8)>) {
    let priority = separation_priority;
    let ok = |a: u8, b: u8| a == b || a == 0 || b == 0 || allowed.contains(&(a.min(b), a.max(b)));
    let [nx, ny, nz] = map.dims;
    let src = map.data.clone();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let v = map.index(i, j, k);
                let a = src[v];
                if a == 0 {
                    continue;
                }
                let mut neighbours = [None; 6];
                if i > 0 {
                    neighbours[0] = Some(v - 1);
                }
                if i + 1 < nx {
                    neighbours[1] = Some(v + 1);
                }
                if j > 0 {
                    neighbours[2] = Some(v - nx);
                }
                if j + 1 < ny {
                    neighbours[3] = Some(v + nx);
                }
                if k > 0 {
                    neighbours[4] = Some(v - nx * ny);
                }
                if k + 1 < nz {
                    neighbours[5] = Some(v + nx * ny);
                }
                let loses = neighbours.iter().flatten().any(|&w| {
                    let b = src[w];
                    !ok(a, b) && priority(b) > priority(a)
                });
                if loses {
                    map.data[v] = 0;
                }
            }
        }
    }
}

/// Smallest distance (mm, between voxel centres) kept between two blood
/// pools that must not touch. Drawn primitives overlap or nearly touch in
/// places (the aortic root and the RV infundibulum, for one), and a
/// one-voxel gap there is a "contact" for any model that cannot resolve a
/// voxel: a learned template would show a VSD or an overriding aorta in
/// every heart. Real septa and walls are millimetres thick.
pub const MIN_POOL_GAP_MM: f32 = 4.0;

/// Widens every gap between blood pools that must not touch to
/// [`MIN_POOL_GAP_MM`]: voxels of the lower-priority pool that close to a
/// higher-priority one become myocardium between the two ventricles (the
/// septum) and background elsewhere. Pairs the design connects (valves,
/// roots, defects) are left alone.
fn widen_unintended_gaps(map: &mut LabelMap, allowed: &BTreeSet<(u8, u8)>) {
    let pools: Vec<Structure> = Structure::ALL
        .into_iter()
        .filter(|s| s.is_blood_pool())
        .collect();
    let mut by_priority = pools.clone();
    by_priority.sort_by_key(|s| std::cmp::Reverse(separation_priority(s.label())));
    for s in by_priority {
        let losers: Vec<u8> = pools
            .iter()
            .map(|t| t.label())
            .filter(|&t| {
                t != s.label()
                    && separation_priority(t) < separation_priority(s.label())
                    && !allowed.contains(&(t.min(s.label()), t.max(s.label())))
            })
            .collect();
        if losers.is_empty() || map.count(s) == 0 {
            continue;
        }
        let d = crate::labelmap::distance::distance_within(map, s, MIN_POOL_GAP_MM as f64);
        let ventricles = [Structure::LV.label(), Structure::RV.label()];
        for (v, l) in map.data.iter_mut().enumerate() {
            if losers.contains(l) && d[v] <= MIN_POOL_GAP_MM {
                *l = if ventricles.contains(l) && ventricles.contains(&s.label()) {
                    Structure::Myo.label()
                } else {
                    0
                };
            }
        }
    }
}

/// Which of two structures keeps a contested voxel: ventricles, then
/// arteries, then atria, then myocardium.
fn separation_priority(l: u8) -> u8 {
    [0, 7, 6, 3, 2, 1, 5, 4][l as usize]
}

/// An isotropic `dims` grid of `spacing_mm` centred on the world origin,
/// every voxel labelled by `label_at` its centre (mm). Parallel over z
/// slices; the result does not depend on the thread count.
pub(crate) fn rasterize_centred(
    dims: [usize; 3],
    spacing_mm: f64,
    label_at: &(dyn Fn(nalgebra::Vector3<f64>) -> u8 + Sync),
) -> LabelMap {
    use rayon::prelude::*;
    let origin = dims.map(|n| -spacing_mm * (n as f64 - 1.0) / 2.0);
    let mut map = LabelMap::isotropic(dims, spacing_mm, origin);
    map.data
        .par_chunks_mut(dims[0] * dims[1])
        .enumerate()
        .for_each(|(k, out)| {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = nalgebra::Vector3::new(
                        origin[0] + spacing_mm * i as f64,
                        origin[1] + spacing_mm * j as f64,
                        origin[2] + spacing_mm * k as f64,
                    );
                    out[i + dims[0] * j] = label_at(p);
                }
            }
        });
    map
}

/// Keeps only the designed contacts (`allowed`, pairs of labels, smaller
/// first): blood pools that must not touch are moved [`MIN_POOL_GAP_MM`]
/// apart and lose any remaining face contact, and every structure keeps
/// its largest component.
pub(crate) fn clean_contacts(map: &mut LabelMap, allowed: &BTreeSet<(u8, u8)>) {
    widen_unintended_gaps(map, allowed);
    separate_unintended_contacts(map, allowed);
    diagnose::keep_largest_components(map);
}

/// Builds one subject's label map from its parameters.
pub fn build_label_map(params: &HeartParams, opts: &CohortOptions) -> Result<LabelMap> {
    let dims = [opts.size; 3];
    let mut map = params.rasterize(dims, opts.spacing_mm);
    let allowed: BTreeSet<(u8, u8)> = params
        .contacts
        .iter()
        .map(|(a, b)| (a.label().min(b.label()), a.label().max(b.label())))
        .collect();
    clean_contacts(&mut map, &allowed);
    for s in Structure::ALL {
        if map.count(s) == 0 {
            return Err(Error::Invalid(format!(
                "phantom lost its {} (grid too coarse?)",
                s.name()
            )));
        }
    }
    Ok(map)
}

/// What defines one subject, in its style.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum PhantomParams {
    Ellipsoid(Box<HeartParams>),
    Real(Box<real::RealParams>),
}

/// Samples and builds one subject (the real style loads its base first;
/// the shipped one once per process).
pub fn generate_subject(
    plan: &SubjectPlan,
    opts: &CohortOptions,
) -> Result<(PhantomParams, LabelMap)> {
    opts.check()?;
    let bases = load_bases(opts)?;
    build_subject(plan, opts, &bases)
}

/// The real style's bases, loaded (each refused with its file and the
/// cause); none for the ellipsoid style.
fn load_bases(opts: &CohortOptions) -> Result<Vec<real::BaseRef>> {
    match opts.style {
        PhantomStyle::Real => opts.bases.iter().map(real::BaseChoice::load).collect(),
        PhantomStyle::Ellipsoid => Ok(Vec::new()),
    }
}

/// [`generate_subject`] with the real style's bases already loaded.
fn build_subject(
    plan: &SubjectPlan,
    opts: &CohortOptions,
    bases: &[real::BaseRef],
) -> Result<(PhantomParams, LabelMap)> {
    if !bases.is_empty() {
        let base = &bases[plan.index % bases.len()];
        let grid = ([opts.size; 3], opts.spacing_mm);
        let (params, map) = real::build_subject(
            &plan.diagnosis,
            opts.seed,
            plan.index,
            grid,
            &opts.shape,
            base,
        )?;
        return Ok((PhantomParams::Real(Box::new(params)), map));
    }
    let mut rng = crate::base::rng::phantom_rng(opts.seed, plan.index);
    let params = HeartParams::sample(&plan.diagnosis, &mut rng)?;
    let map = build_label_map(&params, opts)?;
    Ok((PhantomParams::Ellipsoid(Box::new(params)), map))
}

#[derive(Serialize)]
struct SubjectRecord<'a> {
    subject: &'a str,
    diagnosis: String,
    split: &'static str,
    file: String,
    seed: u64,
    index: usize,
    params: &'a PhantomParams,
}

#[derive(Serialize)]
struct CohortRecord<'a> {
    generator: &'static str,
    version: &'static str,
    style: PhantomStyle,
    seed: u64,
    n: usize,
    size: usize,
    spacing_mm: f64,
    labels: &'static str,
    subjects: Vec<SubjectRecord<'a>>,
}

/// The diagnosis table of the planned subjects ([`crate::labelmap::dataset`]).
pub fn diagnosis_csv(plans: &[SubjectPlan]) -> String {
    dataset::diagnosis_csv(
        plans
            .iter()
            .map(|p| (p.name.as_str(), &p.diagnosis, p.split)),
    )
}

/// `phantom` writes into a folder only when it is new, empty, or an earlier
/// phantom cohort: then only the files its `subjects.json` lists (labels,
/// images), the tables and the appearance record may be there. A user's own
/// cohort (real labels, a diagnosis table) is never overwritten.
fn refuse_foreign_cohort_files(folder: &dataset::CohortDir) -> Result<()> {
    let record: Option<serde_json::Value> = std::fs::read(folder.root().join("subjects.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .filter(|v: &serde_json::Value| v["generator"] == "chdmesh phantom");
    let subjects: Vec<String> = record
        .as_ref()
        .and_then(|v| v["subjects"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter_map(|s| s["subject"].as_str().map(str::to_string))
        .collect();
    let mut written = vec![
        folder.root().join("subjects.json"),
        folder.table_path(),
        folder.images_dir().join("appearance.json"),
    ];
    for s in &subjects {
        written.push(folder.label_path(s));
        written.push(folder.image_path(s));
    }
    let earlier = record.is_some();
    let known = |rel: &Path| earlier && written.contains(&folder.root().join(rel));
    crate::base::fsutil::refuse_unknown_files(folder.root(), &known, "chdmesh phantom")
}

/// What [`write_cohort`] wrote: the subjects, and the real style's
/// rejected draws over all of them.
pub struct WrittenCohort {
    pub plans: Vec<SubjectPlan>,
    pub redrawn: real::Redraws,
}

impl WrittenCohort {
    /// "N draws redrawn (merged a, volume b, defect c, wall d)", or `None`
    /// when none was.
    pub fn redraw_summary(&self) -> Option<String> {
        let r = &self.redrawn;
        let n = r.merged + r.volume + r.defect + r.wall;
        (n > 0).then(|| {
            format!(
                "{n} draws redrawn (structures merged {}, a volume out of its range {}, a defect that could not be cut {}, a perforated wall {})",
                r.merged,
                r.volume,
                r.defect,
                r.wall
            )
        })
    }
}

/// Generates the cohort into `out`: `labels/<subject>.nii.gz`,
/// `diagnosis.csv` and `subjects.json`. Subjects run in parallel.
pub fn write_cohort(
    out: &Path,
    opts: &CohortOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<WrittenCohort> {
    use rayon::prelude::*;
    let plans = if opts.types.is_empty() {
        plan_cohort(opts.n)?
    } else {
        plan_mix(
            &opts.types.iter().map(|d| (*d, 1)).collect::<Vec<_>>(),
            opts.n,
        )?
    };
    opts.check()?;
    let folder = dataset::CohortDir::new(out);
    refuse_foreign_cohort_files(&folder)?;
    let labels_dir = folder.labels_dir();
    std::fs::create_dir_all(&labels_dir).map_err(|e| Error::io(&labels_dir, e))?;
    if opts.image.is_some() {
        let dir = folder.images_dir();
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    }
    let bases = load_bases(opts)?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let written: Vec<(PhantomParams, Option<crate::synth::Appearance>)> = plans
        .par_iter()
        .map(|plan| {
            let (params, map) = build_subject(plan, opts, &bases)?;
            let file = folder.label_path(&plan.name);
            nifti::write_label_map(&file, &map, LabelConvention::ImageChd)?;
            let appearance = match &opts.image {
                Some(o) => {
                    let image = crate::synth::synthesize(&map, o, &plan.name)?;
                    image.write(&folder.image_path(&plan.name))?;
                    Some(image.appearance)
                }
                None => None,
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(n, plans.len());
            Ok((params, appearance))
        })
        .collect::<Result<_>>()?;
    let (params, appearances): (Vec<PhantomParams>, Vec<_>) = written.into_iter().unzip();
    if opts.image.is_some() {
        write_appearances(&folder, &plans, &appearances)?;
    }
    let record = CohortRecord {
        generator: "chdmesh phantom",
        version: env!("CARGO_PKG_VERSION"),
        style: opts.style,
        seed: opts.seed,
        n: opts.n,
        size: opts.size,
        spacing_mm: opts.spacing_mm,
        labels: LabelConvention::ImageChd.name(),
        subjects: plans
            .iter()
            .zip(&params)
            .map(|(p, hp)| SubjectRecord {
                subject: &p.name,
                diagnosis: p.diagnosis.to_string(),
                split: p.split.name(),
                file: format!("labels/{}.nii.gz", p.name),
                seed: opts.seed,
                index: p.index,
                params: hp,
            })
            .collect(),
    };
    let json = serde_json::to_vec_pretty(&record)
        .map_err(|e| Error::Invalid(format!("serialising subjects.json: {e}")))?;
    crate::base::fsutil::write_atomic(&out.join("subjects.json"), &json)?;
    crate::base::fsutil::write_atomic(&folder.table_path(), diagnosis_csv(&plans).as_bytes())?;
    Ok(WrittenCohort {
        plans,
        redrawn: total_redraws(&params),
    })
}

/// The real style's rejected draws over a cohort (without the reasons).
fn total_redraws(params: &[PhantomParams]) -> real::Redraws {
    let mut total = real::Redraws::default();
    for p in params {
        if let PhantomParams::Real(r) = p {
            total.merged += r.redrawn.merged;
            total.volume += r.redrawn.volume;
            total.defect += r.redrawn.defect;
            total.wall += r.redrawn.wall;
        }
    }
    total
}

/// `images/appearance.json`: what was drawn for every subject's image.
fn write_appearances(
    folder: &dataset::CohortDir,
    plans: &[SubjectPlan],
    appearances: &[Option<crate::synth::Appearance>],
) -> Result<()> {
    let mut by_subject = serde_json::Map::new();
    for (p, a) in plans.iter().zip(appearances) {
        by_subject.insert(p.name.clone(), serde_json::to_value(a)?);
    }
    let path = folder.images_dir().join("appearance.json");
    crate::base::fsutil::write_atomic(&path, &serde_json::to_vec_pretty(&by_subject)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_cohort_follows_imagechd() {
        let plans = plan_cohort(111).unwrap();
        assert_eq!(plans.len(), 111);
        for (t, n) in IMAGECHD_COMPOSITION {
            let d: Diagnosis = t.parse().unwrap();
            assert_eq!(plans.iter().filter(|p| p.diagnosis == d).count(), n, "{t}");
        }
        let count = |s| plans.iter().filter(|p| p.split == s).count();
        let (tr, va, te) = (
            count(Split::Train),
            count(Split::Validation),
            count(Split::Test),
        );
        assert_eq!(tr + va + te, 111);
        // ImageCHD: 68 / 8 / 34 of 110.
        assert!(
            (tr as i64 - 68).abs() <= 3
                && (va as i64 - 8).abs() <= 2
                && (te as i64 - 34).abs() <= 2,
            "{tr}/{va}/{te}"
        );
    }

    #[test]
    fn small_cohorts_keep_every_type() {
        let plans = plan_cohort(20).unwrap();
        assert_eq!(plans.len(), 20);
        for (t, _) in IMAGECHD_COMPOSITION {
            let d: Diagnosis = t.parse().unwrap();
            assert!(plans.iter().any(|p| p.diagnosis == d), "{t} missing");
        }
        assert_eq!(plan_cohort(5).unwrap().len(), 5);
        assert!(plan_cohort(0).is_err());
    }
}
