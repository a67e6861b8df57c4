//! Reconstruction accuracy as in the paper's tables (`chdmesh eval`): Dice
//! per structure and whole heart, for seen subjects (their training codes)
//! and unseen subjects (codes fitted with [`crate::model::fit`]), with and
//! without the correction network.
//!
//! - Dice of structure c: `2 |A_c ∩ B_c| / (|A_c| + |B_c|)` over voxels, A the
//!   ground truth, B the reconstruction's label map (argmax channel,
//!   background below 0.5, as the reference). WH is the Dice of the union
//!   of all seven structures (foreground against background). A structure
//!   absent from both is Dice 1. With `largest_component` each structure's
//!   largest 6-connected component alone is scored (the paper's fix for
//!   islands, and what the template stage meshes).
//! - Grid: the subject's own grid, every `grid_step`-th voxel per axis (the
//!   centres kept exactly; 2 turns 128^3 into 64^3 and costs an eighth),
//!   so the figure is the full-grid Dice estimated on a regular subsample.
//! - **VSD analysis** (the paper's, for every subject diagnosed with a VSD):
//!   the defect is where the LV and RV blood pools meet. Its region is
//!   every voxel within one voxel (26-neighbourhood) of a voxel pair LV|RV
//!   sharing a face, so a one-voxel shift of a thin interface is not a
//!   total miss; Dice of that region between the ground truth and the
//!   reconstruction, the LV-RV contact areas (mm^2), and *missed*: the
//!   reconstruction's contact is below the topology checker's threshold
//!   ([`diagnose::DEFAULT_MIN_CONTACT_MM2`]) while the truth's is not.
//! - **Diagnosis consistency**: `diagnose` (the topology checker, default
//!   threshold) on every reconstruction, with and without correction,
//!   against the subject's diagnosis; and, as the ceiling of what the grid
//!   allows, on the ground truth subsampled to the same grid (a thin
//!   septum or defect can vanish at a coarse `grid_step`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::base::anatomy::{Defect, Diagnosis, Reading, Structure};
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::labelmap::dataset::{CohortDir, CohortRow, Split};
use crate::labelmap::LabelMap;
use crate::model::checkpoint::{self, LoadedModel};
use crate::model::fit::{self, FitOptions};
use crate::model::samples;

/// Index of the whole heart in a Dice row (after the seven structures).
pub const WHOLE_HEART: usize = Structure::COUNT;

/// A Dice row: the seven structures in [`Structure::ALL`] order, then the
/// whole heart ([`WHOLE_HEART`]).
pub type DiceRow = [f64; Structure::COUNT + 1];

/// Column names of a Dice row: the seven structures, then WH.
pub fn dice_names() -> Vec<&'static str> {
    Structure::ALL
        .iter()
        .map(|s| s.name())
        .chain(std::iter::once("WH"))
        .collect()
}

/// Dice per structure (ImageCHD order) and whole heart, see the module docs.
pub fn dice(truth: &[u8], pred: &[u8]) -> DiceRow {
    let mut inter = [0u64; Structure::COUNT + 1];
    let mut a = [0u64; Structure::COUNT + 1];
    let mut b = [0u64; Structure::COUNT + 1];
    for (&t, &p) in truth.iter().zip(pred) {
        let wh = WHOLE_HEART;
        if t > 0 {
            a[t as usize - 1] += 1;
            a[wh] += 1;
        }
        if p > 0 {
            b[p as usize - 1] += 1;
            b[wh] += 1;
        }
        if t > 0 && t == p {
            inter[t as usize - 1] += 1;
        }
        if t > 0 && p > 0 {
            inter[wh] += 1;
        }
    }
    std::array::from_fn(|c| {
        if a[c] + b[c] == 0 {
            1.0
        } else {
            2.0 * inter[c] as f64 / (a[c] + b[c]) as f64
        }
    })
}

/// Every `step`-th voxel of a map per axis, with the matching affine.
pub fn subsample(map: &LabelMap, step: usize) -> LabelMap {
    let step = step.max(1);
    let dims = map.dims.map(|n| n.div_ceil(step));
    let mut affine = map.affine;
    for c in 0..3 {
        for r in 0..3 {
            affine[(r, c)] *= step as f64;
        }
    }
    let mut out = LabelMap::new(dims, affine);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let v = out.index(i, j, k);
                out.data[v] = map.data[map.index(i * step, j * step, k * step)];
            }
        }
    }
    out
}

#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Split of `diagnosis.csv` whose subjects are fitted (unseen).
    pub split: Split,
    pub fit: FitOptions,
    pub grid_step: usize,
    /// At most this many of each set (seen first in code order, unseen in
    /// table order); `None` = all.
    pub max_subjects: Option<usize>,
    pub sets: EvalSets,
    /// Keep each structure's largest 6-connected component of every
    /// reconstruction before scoring, as the template stage does before
    /// meshing and the paper's post-processing of islands; off is the
    /// reference's raw argmax.
    pub largest_component: bool,
    /// Unseen subjects fitted at once, each on one torch thread; 0 = one
    /// per core. The figures do not depend on it.
    pub workers: usize,
}

/// Which subjects an evaluation covers: seen alone is the quick check of a
/// trained model (no fitting).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EvalSets {
    #[default]
    Both,
    Seen,
    Unseen,
}

impl std::str::FromStr for EvalSets {
    type Err = Error;
    fn from_str(s: &str) -> Result<EvalSets> {
        match s {
            "both" => Ok(EvalSets::Both),
            "seen" => Ok(EvalSets::Seen),
            "unseen" => Ok(EvalSets::Unseen),
            _ => Err(Error::Parse(format!(
                "unknown sets '{s}' (expected both, seen or unseen)"
            ))),
        }
    }
}

/// Whether a subject was a training subject (its code learnt) or fitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SubjectSet {
    Seen,
    Unseen,
}

impl SubjectSet {
    pub const ALL: [SubjectSet; 2] = [SubjectSet::Seen, SubjectSet::Unseen];

    pub fn name(self) -> &'static str {
        match self {
            SubjectSet::Seen => "seen",
            SubjectSet::Unseen => "unseen",
        }
    }
}

impl std::fmt::Display for SubjectSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The defect region of a label map (see the module docs): voxels within
/// one voxel of an LV|RV face.
pub fn vsd_region(map: &LabelMap) -> Vec<bool> {
    let (lv, rv) = (Structure::LV.label(), Structure::RV.label());
    let [nx, ny, nz] = map.dims;
    let mut contact = vec![false; map.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let a = map.data[map.index(i, j, k)];
                if a != lv && a != rv {
                    continue;
                }
                let other = if a == lv { rv } else { lv };
                for (di, dj, dk) in [(1, 0, 0), (0, 1, 0), (0, 0, 1)] {
                    let (x, y, z) = (i + di, j + dj, k + dk);
                    if x < nx && y < ny && z < nz && map.data[map.index(x, y, z)] == other {
                        contact[map.index(i, j, k)] = true;
                        contact[map.index(x, y, z)] = true;
                    }
                }
            }
        }
    }
    let mut region = vec![false; map.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if !contact[map.index(i, j, k)] {
                    continue;
                }
                for z in k.saturating_sub(1)..(k + 2).min(nz) {
                    for y in j.saturating_sub(1)..(j + 2).min(ny) {
                        for x in i.saturating_sub(1)..(i + 2).min(nx) {
                            region[map.index(x, y, z)] = true;
                        }
                    }
                }
            }
        }
    }
    region
}

fn region_dice(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut na, mut nb) = (0u64, 0u64, 0u64);
    for (&x, &y) in a.iter().zip(b) {
        na += x as u64;
        nb += y as u64;
        inter += (x && y) as u64;
    }
    if na + nb == 0 {
        1.0
    } else {
        2.0 * inter as f64 / (na + nb) as f64
    }
}

/// One reconstruction of a VSD subject against its ground truth.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VsdResult {
    pub dice: f64,
    pub truth_contact_mm2: f64,
    pub contact_mm2: f64,
    pub missed: bool,
}

/// [`VsdResult`] of `pred` against `truth` (same grid).
pub fn vsd_analysis(truth: &LabelMap, pred: &LabelMap) -> VsdResult {
    let (lv, rv) = (
        Structure::LV.label() as usize,
        Structure::RV.label() as usize,
    );
    let truth_contact_mm2 = diagnose::contact_areas(truth)[lv][rv];
    let contact_mm2 = diagnose::contact_areas(pred)[lv][rv];
    let threshold = diagnose::DEFAULT_MIN_CONTACT_MM2;
    VsdResult {
        dice: region_dice(&vsd_region(truth), &vsd_region(pred)),
        truth_contact_mm2,
        contact_mm2,
        missed: truth_contact_mm2 >= threshold && contact_mm2 < threshold,
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SubjectDice {
    pub subject: String,
    #[serde(with = "crate::base::anatomy::diagnosis_text")]
    pub diagnosis: Diagnosis,
    pub set: SubjectSet,
    pub with_correction: DiceRow,
    pub without_correction: DiceRow,
    /// VSD analysis with and without correction (VSD subjects only).
    pub vsd: Option<[VsdResult; 2]>,
    /// `diagnose` on the reconstruction with and without correction.
    pub diagnosed: [Reading; 2],
    /// `diagnose` on the ground truth at the evaluation grid.
    pub truth_diagnosed: Reading,
    /// Wall time of the subject (fit included for unseen ones).
    pub seconds: f64,
}

/// One subject to score: its name, diagnosis, set and codes (z_s, z_ds).
struct Scored<'a> {
    name: &'a str,
    diagnosis: &'a Diagnosis,
    set: SubjectSet,
    codes: (tch::Tensor, tch::Tensor),
}

fn evaluate_one(
    model: &LoadedModel,
    subject: Scored,
    truth: &LabelMap,
    opts: &EvalOptions,
) -> SubjectDice {
    let Scored {
        name,
        diagnosis: d,
        set,
        codes,
    } = subject;
    let t = std::time::Instant::now();
    let grid = subsample(truth, opts.grid_step);
    let (mut s0, mut s1) =
        fit::reconstruct_label_maps(model, d, &codes.0, &codes.1, grid.dims, grid.affine);
    if opts.largest_component {
        diagnose::keep_largest_components(&mut s0);
        diagnose::keep_largest_components(&mut s1);
    }
    let diagnose = diagnose::read_heart;
    SubjectDice {
        subject: name.to_string(),
        diagnosis: *d,
        set,
        with_correction: dice(&grid.data, &s1.data),
        without_correction: dice(&grid.data, &s0.data),
        vsd: d
            .has(Defect::VSD)
            .then(|| [vsd_analysis(&grid, &s1), vsd_analysis(&grid, &s0)]),
        diagnosed: [diagnose(&s1), diagnose(&s0)],
        truth_diagnosed: diagnose(&grid),
        seconds: t.elapsed().as_secs_f64(),
    }
}

/// Seen subjects (the model's training subjects found in `data`) and the
/// fitted subjects of `opts.split`; `progress` is called after each.
pub fn evaluate(
    model: &LoadedModel,
    data: &Path,
    opts: &EvalOptions,
    progress: &(dyn Fn(&SubjectDice) + Sync),
) -> Result<Vec<SubjectDice>> {
    evaluate_continuing(model, data, opts, &[], progress)
}

/// The row of `done` for `subject` of `set`, if any.
fn done_row<'a>(
    done: &'a [SubjectDice],
    set: SubjectSet,
    subject: &str,
) -> Option<&'a SubjectDice> {
    done.iter().find(|r| r.set == set && r.subject == subject)
}

/// [`evaluate`], taking the rows of `done` (an interrupted run's, made under
/// the same settings) instead of scoring their subjects again; `progress`
/// is called for the new rows only.
pub fn evaluate_continuing(
    model: &LoadedModel,
    data: &Path,
    opts: &EvalOptions,
    done: &[SubjectDice],
    progress: &(dyn Fn(&SubjectDice) + Sync),
) -> Result<Vec<SubjectDice>> {
    let folder = CohortDir::new(data);
    let table = folder.read_table()?;
    let limit = opts.max_subjects.unwrap_or(usize::MAX);
    let mut rows = Vec::new();
    let seen_limit = if opts.sets == EvalSets::Unseen {
        0
    } else {
        limit
    };
    tch::set_num_threads(1);
    for (i, name) in model.config.subjects.iter().enumerate().take(seen_limit) {
        if let Some(r) = done_row(done, SubjectSet::Seen, name) {
            rows.push(r.clone());
            continue;
        }
        let d: Diagnosis = model.config.diagnoses[i].parse()?;
        let truth = folder.read_subject(name)?;
        let codes = (
            model.z_s.get(i as i64).unsqueeze(0),
            model.z_ds.get(i as i64).unsqueeze(0),
        );
        let subject = Scored {
            name,
            diagnosis: &d,
            set: SubjectSet::Seen,
            codes,
        };
        let r = evaluate_one(model, subject, &truth, opts);
        progress(&r);
        rows.push(r);
    }
    if opts.sets == EvalSets::Seen {
        return Ok(rows);
    }
    let unseen: Vec<_> = table
        .iter()
        .filter(|r| r.split == Some(opts.split))
        .take(limit)
        .collect();
    if unseen.is_empty() {
        return Err(Error::Invalid(format!(
            "no subjects of split '{}' in {}",
            opts.split,
            folder.table_path().display()
        )));
    }
    let todo: Vec<&CohortRow> = unseen
        .iter()
        .copied()
        .filter(|r| done_row(done, SubjectSet::Unseen, &r.subject).is_none())
        .collect();
    let mut fitted = fit_unseen(model, &folder, &todo, opts, progress)?.into_iter();
    for r in &unseen {
        match done_row(done, SubjectSet::Unseen, &r.subject) {
            Some(d) => rows.push(d.clone()),
            None => rows.extend(fitted.next()),
        }
    }
    Ok(rows)
}

/// Fits and scores the unseen subjects, `opts.workers` at a time (each
/// worker its own copy of the model, one torch thread each, so the figures
/// do not depend on the number of workers); rows in table order.
fn fit_unseen(
    model: &LoadedModel,
    folder: &CohortDir,
    unseen: &[&CohortRow],
    opts: &EvalOptions,
    progress: &(dyn Fn(&SubjectDice) + Sync),
) -> Result<Vec<SubjectDice>> {
    let one = |m: &LoadedModel, row: &CohortRow| -> Result<SubjectDice> {
        tch::set_num_threads(1);
        let t = std::time::Instant::now();
        let truth = folder.read_subject(&row.subject)?;
        let r = fit::fit(m, &samples::prepare(&truth), &row.diagnosis, &opts.fit)?;
        let subject = Scored {
            name: &row.subject,
            diagnosis: &row.diagnosis,
            set: SubjectSet::Unseen,
            codes: (r.z_s, r.z_ds),
        };
        let mut scored = evaluate_one(m, subject, &truth, opts);
        scored.seconds = t.elapsed().as_secs_f64(); // the fit included
        progress(&scored);
        Ok(scored)
    };
    let workers = match opts.workers {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(unseen.len().max(1));
    if workers <= 1 {
        return unseen.iter().map(|row| one(model, row)).collect();
    }
    let results = checkpoint::par_map_with_model(&model.dir, workers, unseen, |m, row| match m {
        Ok(m) => one(m, row),
        Err(e) => Err(Error::Invalid(e.to_string())),
    })?;
    results.into_iter().collect()
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// `{"seen": {"WH": {"mean", "std"}, "LV": ..}, "unseen": {..}}` with the
/// correction, and the same under `"without_correction"`.
pub fn summary(rows: &[SubjectDice]) -> serde_json::Value {
    let block = |set: SubjectSet, with: bool| {
        let mut m = serde_json::Map::new();
        for (c, name) in dice_names().into_iter().enumerate() {
            let v: Vec<f64> = rows
                .iter()
                .filter(|r| r.set == set)
                .map(|r| {
                    if with {
                        r.with_correction[c]
                    } else {
                        r.without_correction[c]
                    }
                })
                .collect();
            if v.is_empty() {
                continue;
            }
            let (mean, std) = mean_std(&v);
            m.insert(
                name.to_string(),
                serde_json::json!({ "mean": mean, "std": std, "n": v.len() }),
            );
        }
        serde_json::Value::Object(m)
    };
    let vsd = |set: SubjectSet, with: usize| {
        let v: Vec<&VsdResult> = rows
            .iter()
            .filter(|r| r.set == set)
            .filter_map(|r| r.vsd.as_ref().map(|x| &x[with]))
            .collect();
        if v.is_empty() {
            return serde_json::Value::Null;
        }
        let (mean, std) = mean_std(&v.iter().map(|x| x.dice).collect::<Vec<_>>());
        serde_json::json!({ "dice": { "mean": mean, "std": std }, "n": v.len(), "missed": v.iter().filter(|x| x.missed).count() })
    };
    let consistency = |set: SubjectSet| {
        let c = Consistency::of(rows, set);
        if c.n == 0 {
            return serde_json::Value::Null;
        }
        serde_json::json!({
            "n": c.n,
            "consistent": c.with_correction,
            "consistent_without_correction": c.without_correction,
            "truth_consistent": c.truth,
        })
    };
    serde_json::json!({
        "seen": block(SubjectSet::Seen, true),
        "unseen": block(SubjectSet::Unseen, true),
        "without_correction": { "seen": block(SubjectSet::Seen, false), "unseen": block(SubjectSet::Unseen, false) },
        "vsd": {
            "seen": vsd(SubjectSet::Seen, 0), "unseen": vsd(SubjectSet::Unseen, 0),
            "without_correction": { "seen": vsd(SubjectSet::Seen, 1), "unseen": vsd(SubjectSet::Unseen, 1) },
        },
        "diagnosis": { "seen": consistency(SubjectSet::Seen), "unseen": consistency(SubjectSet::Unseen) },
    })
}

/// How many reconstructions of a set `diagnose` as the subject's own type.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Consistency {
    pub n: usize,
    pub with_correction: usize,
    pub without_correction: usize,
    /// The ground truth at the evaluation grid (the ceiling).
    pub truth: usize,
}

impl Consistency {
    pub fn of(rows: &[SubjectDice], set: SubjectSet) -> Consistency {
        let mut c = Consistency::default();
        for r in rows.iter().filter(|r| r.set == set) {
            c.n += 1;
            c.with_correction += r.diagnosed[0].is(&r.diagnosis) as usize;
            c.without_correction += r.diagnosed[1].is(&r.diagnosis) as usize;
            c.truth += r.truth_diagnosed.is(&r.diagnosis) as usize;
        }
        c
    }
}

/// One defect over a set: how many subjects have it and how many of their
/// reconstructions (with correction) still show it; how many subjects lack it
/// and how many of their reconstructions show it anyway. The paper's claim
/// (baselines lose small VSDs and the PuA disconnection) is a `kept` count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DefectTally {
    pub defect: Defect,
    pub present: usize,
    pub kept: usize,
    pub absent: usize,
    pub added: usize,
}

/// [`DefectTally`] of every defect, in [`Defect::ALL`] order.
pub fn defect_tallies(rows: &[SubjectDice], set: SubjectSet) -> Vec<DefectTally> {
    let mut out: Vec<DefectTally> = Defect::ALL
        .iter()
        .map(|&defect| DefectTally {
            defect,
            present: 0,
            kept: 0,
            absent: 0,
            added: 0,
        })
        .collect();
    for r in rows.iter().filter(|r| r.set == set) {
        let (truth, recon) = (r.diagnosis, &r.diagnosed[0]);
        for t in &mut out {
            // A reconstruction that is not a heart keeps no defect and adds none.
            let recon_has = recon.heart().is_some_and(|d| d.has(t.defect));
            match (truth.has(t.defect), recon_has) {
                (true, kept) => {
                    t.present += 1;
                    t.kept += kept as usize;
                }
                (false, added) => {
                    t.absent += 1;
                    t.added += added as usize;
                }
            }
        }
    }
    out
}

/// `mean ± std` of column `c` of a [`DiceRow`] over `rows`.
pub fn dice_cell(rows: &[&SubjectDice], c: usize, with_correction: bool) -> String {
    let v: Vec<f64> = rows
        .iter()
        .map(|r| {
            if with_correction {
                r.with_correction[c]
            } else {
                r.without_correction[c]
            }
        })
        .collect();
    let (m, sd) = mean_std(&v);
    format!("{m:.3} ± {sd:.3}")
}

/// The VSD analysis of a set: (subjects, mean defect Dice, missed).
pub fn vsd_counts(
    rows: &[SubjectDice],
    set: SubjectSet,
    with_correction: bool,
) -> Option<(usize, f64, usize)> {
    let k = if with_correction { 0 } else { 1 };
    let v: Vec<&VsdResult> = rows
        .iter()
        .filter(|r| r.set == set)
        .filter_map(|r| r.vsd.as_ref().map(|x| &x[k]))
        .collect();
    if v.is_empty() {
        return None;
    }
    let (m, _) = mean_std(&v.iter().map(|x| x.dice).collect::<Vec<_>>());
    Some((v.len(), m, v.iter().filter(|x| x.missed).count()))
}

/// The paper-shaped Markdown table: rows seen/unseen x with/without
/// correction, columns the structures and WH, `mean ± std`.
pub fn markdown(rows: &[SubjectDice]) -> String {
    let names = dice_names();
    let mut s = format!(
        "| set | correction | {} |\n|---|---|{}\n",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for set in SubjectSet::ALL {
        for with in [true, false] {
            let sel: Vec<&SubjectDice> = rows.iter().filter(|r| r.set == set).collect();
            if sel.is_empty() {
                continue;
            }
            let cells: Vec<String> = (0..names.len()).map(|c| dice_cell(&sel, c, with)).collect();
            s.push_str(&format!(
                "| {set} (n={}) | {} | {} |\n",
                sel.len(),
                if with { "yes" } else { "no" },
                cells.join(" | ")
            ));
        }
    }
    s.push_str("\nVSD analysis (defect region = within one voxel of the LV-RV interface):\n\n");
    s.push_str("| set | correction | VSD subjects | defect Dice | missed defects |\n|---|---|---|---|---|\n");
    for set in SubjectSet::ALL {
        for (k, with) in [(0, "yes"), (1, "no")] {
            let v: Vec<&VsdResult> = rows
                .iter()
                .filter(|r| r.set == set)
                .filter_map(|r| r.vsd.as_ref().map(|x| &x[k]))
                .collect();
            if v.is_empty() {
                continue;
            }
            let (m, sd) = mean_std(&v.iter().map(|x| x.dice).collect::<Vec<_>>());
            s.push_str(&format!(
                "| {set} | {with} | {} | {m:.3} ± {sd:.3} | {} |\n",
                v.len(),
                v.iter().filter(|x| x.missed).count()
            ));
        }
    }
    s.push_str(
        "\nDiagnosis consistency (`diagnose` on each reconstruction = the subject's diagnosis; ",
    );
    s.push_str("the last column is the ground truth at the same grid):\n\n");
    s.push_str("| set | subjects | with correction | without correction | ground truth |\n|---|---|---|---|---|\n");
    for set in SubjectSet::ALL {
        let c = Consistency::of(rows, set);
        if c.n > 0 {
            s.push_str(&format!(
                "| {set} | {} | {} | {} | {} |\n",
                c.n, c.with_correction, c.without_correction, c.truth
            ));
        }
    }
    s
}
