//! Evaluations as files, and `chdmesh compare`: a model's eval JSON (with
//! the key that says what it was made from, so a later compare can reuse
//! it), its per-subject CSV and Markdown table, and the comparison of
//! several models (SDF4CHD and the baselines) on the same split.

use std::path::{Path, PathBuf};

use crate::base::anatomy::Defect;
use crate::base::error::{Error, Result};
use crate::base::fsutil::write_atomic;
use crate::labelmap::dataset::Split;
use crate::model::checkpoint;
use crate::model::eval::{self, Consistency, EvalOptions, EvalSets, SubjectDice, SubjectSet};
use crate::model::fit::FitOptions;

/// What `eval` and `compare` share: the data, the split and the fit.
#[derive(Clone, Debug)]
pub struct EvalSettings {
    /// Cohort folder the models were trained on.
    pub data: PathBuf,
    /// Split whose subjects are fitted (unseen).
    pub split: Split,
    pub grid_step: usize,
    pub fit: FitOptions,
    pub max_subjects: Option<usize>,
    pub sets: EvalSets,
    pub largest_component: bool,
    /// Unseen subjects fitted at once (0 = one per core); not part of what
    /// an evaluation is made from, as the figures do not depend on it.
    pub workers: usize,
}

impl EvalSettings {
    fn options(&self) -> EvalOptions {
        EvalOptions {
            split: self.split,
            fit: self.fit.clone(),
            grid_step: self.grid_step,
            max_subjects: self.max_subjects,
            sets: self.sets,
            largest_component: self.largest_component,
            workers: self.workers,
        }
    }
}

/// One model evaluated: its rows and the eval JSON.
pub struct Evaluated {
    pub name: String,
    pub preset: String,
    pub architecture: &'static str,
    pub has_correction: bool,
    pub rows: Vec<SubjectDice>,
    pub json: serde_json::Value,
}

/// What an eval JSON must record to stand for a new evaluation of `model`
/// under `s` (see [`CompareArgs::reuse`]).
fn eval_key(model: &Path, s: &EvalSettings) -> Result<serde_json::Value> {
    Ok(serde_json::json!({
        "model_fingerprint": checkpoint::fingerprint(model)?,
        "data": s.data.display().to_string(),
        "split": s.split,
        "grid_step": s.grid_step,
        "fit": { "iterations": s.fit.iterations, "points": s.fit.points, "code_res": s.fit.code_res, "seed": s.fit.seed },
        "max_subjects": s.max_subjects,
        "sets": s.sets,
        "largest_component": s.largest_component,
    }))
}

/// A previous evaluation of `model` under `s` from `path`, if its key
/// matches; `None` (it is redone) when absent or made otherwise.
pub fn reuse_eval(path: &Path, model: &Path, s: &EvalSettings) -> Result<Option<Evaluated>> {
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(None);
    };
    let Ok(json) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
        eprintln!("compare: {} is not JSON; evaluating again", path.display());
        return Ok(None);
    };
    let key = eval_key(model, s)?;
    let same = key
        .as_object()
        .is_some_and(|k| k.iter().all(|(name, v)| json.get(name) == Some(v)));
    if !same {
        eprintln!(
            "compare: {} was made from another model or settings; evaluating again",
            path.display()
        );
        return Ok(None);
    }
    let rows: Vec<SubjectDice> = serde_json::from_value(json["subjects"].clone())
        .map_err(|e| crate::Error::format(path, format!("subjects: {e}")))?;
    let c = checkpoint::read_config(model)?;
    eprintln!(
        "compare: reusing {} ({} subjects)",
        path.display(),
        rows.len()
    );
    Ok(Some(Evaluated {
        name: model_name(model),
        preset: c.preset.clone(),
        architecture: c.network.architecture.name(),
        has_correction: c.network.architecture.has_correction(),
        rows,
        json,
    }))
}

/// A model's name in tables: its folder's name.
pub fn model_name(model: &Path) -> String {
    model.file_name().map_or_else(
        || model.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Evaluates `model` under `s` (progress lines on stderr). With `json` (the
/// eval JSON it is for), each subject's row is also kept in its
/// [`partial_path`] as it is done, so that a run stopped midway continues
/// from there when started again under the same settings; [`write_eval`]
/// removes that file.
pub fn evaluate_model(model: &Path, s: &EvalSettings, json: Option<&Path>) -> Result<Evaluated> {
    let key = eval_key(model, s)?;
    let m = checkpoint::load(model)?;
    let (partial, done) = match json {
        Some(j) => {
            let (p, done) = PartialRows::open(&partial_path(j), &key)?;
            (Some(p), done)
        }
        None => (None, Vec::new()),
    };
    let rows = eval::evaluate_continuing(&m, &s.data, &s.options(), &done, &|r| {
        if let Some(p) = &partial {
            p.append(r);
        }
        eprintln!(
            "eval {}: {} ({}, {}): WH {:.3}, diagnosed {} ({:.1} s)",
            model.display(),
            r.subject,
            r.set,
            r.diagnosis,
            r.with_correction[eval::WHOLE_HEART],
            r.diagnosed[0],
            r.seconds
        )
    })?;
    let summary = eval::summary(&rows);
    let mut json = serde_json::json!({
        "model": model.display().to_string(),
        "preset": m.config.preset,
        "architecture": m.config.network.architecture.name(),
        "seen": summary["seen"],
        "unseen": summary["unseen"],
        "without_correction": summary["without_correction"],
        "vsd": summary["vsd"],
        "diagnosis": summary["diagnosis"],
        "subjects": rows,
    });
    for (k, v) in key.as_object().expect("the key is an object") {
        json[k] = v.clone();
    }
    Ok(Evaluated {
        name: model_name(model),
        preset: m.config.preset.clone(),
        architecture: m.config.network.architecture.name(),
        has_correction: m.config.network.architecture.has_correction(),
        rows,
        json,
    })
}

/// The rows of an evaluation in progress for the eval JSON `json`.
pub fn partial_path(json: &Path) -> PathBuf {
    let mut name = json.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    json.with_file_name(name)
}

/// An evaluation in progress: the key's JSON on the first line, then one
/// row per line, appended as each subject is done.
struct PartialRows {
    path: PathBuf,
    file: std::sync::Mutex<std::fs::File>,
}

impl PartialRows {
    /// Opens `path`, returning the rows it holds when it was made under
    /// `key` (a torn last line is dropped); one made under another key is
    /// started again. A file there that is not an evaluation in progress is
    /// refused, not replaced.
    fn open(path: &Path, key: &serde_json::Value) -> Result<(PartialRows, Vec<SubjectDice>)> {
        let mut done = Vec::new();
        // Only an absent file is started afresh: one that cannot be read as
        // text is someone's, and is refused below like any foreign file.
        let text = match std::fs::read(path) {
            Ok(bytes) => Some(String::from_utf8(bytes).unwrap_or_default()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(Error::io(path, e)),
        };
        if let Some(text) = text {
            let mut lines = text.lines();
            let head: Option<serde_json::Value> =
                lines.next().and_then(|l| serde_json::from_str(l).ok());
            match head {
                Some(h) if h == *key => {
                    done = lines.map_while(|l| serde_json::from_str(l).ok()).collect();
                    eprintln!(
                        "eval: continuing from {} ({} subjects done)",
                        path.display(),
                        done.len()
                    );
                }
                Some(h) if h.get("model_fingerprint").is_some() => eprintln!(
                    "eval: {} was made from another model or settings; starting again",
                    path.display()
                ),
                _ => {
                    return Err(Error::format(
                        path,
                        "is there but is not an evaluation in progress; move it away",
                    ))
                }
            }
        }
        let mut text = serde_json::to_string(key)? + "\n";
        for r in &done {
            text += &serde_json::to_string(r)?;
            text.push('\n');
        }
        write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let rows = PartialRows {
            path: path.to_path_buf(),
            file: std::sync::Mutex::new(file),
        };
        Ok((rows, done))
    }

    /// Appends `row`; a failed write only costs the continuation, so it is
    /// reported, not fatal.
    fn append(&self, row: &SubjectDice) {
        use std::io::Write;
        let line = serde_json::to_string(row).map(|l| l + "\n");
        let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
        if let Err(e) = line
            .map_err(std::io::Error::other)
            .and_then(|l| f.write_all(l.as_bytes()))
        {
            eprintln!("eval: cannot keep a row in {}: {e}", self.path.display());
        }
    }
}

/// Writes `json` and, beside it, the per-subject CSV and the Markdown table,
/// then removes the evaluation's [`partial_path`]; returns the table.
pub fn write_eval(path: &Path, e: &Evaluated) -> Result<String> {
    write_atomic(path, &serde_json::to_vec_pretty(&e.json)?)?;
    let mut csv = format!(
        "subject,diagnosis,set,correction,{},diagnosed,truth_diagnosed\n",
        eval::dice_names().join(",")
    );
    for r in &e.rows {
        for (k, (corr, d)) in [("yes", &r.with_correction), ("no", &r.without_correction)]
            .into_iter()
            .enumerate()
        {
            let v: Vec<String> = d.iter().map(|x| format!("{x:.5}")).collect();
            csv.push_str(&format!(
                "{},{},{},{corr},{},{},{}\n",
                r.subject,
                r.diagnosis,
                r.set,
                v.join(","),
                r.diagnosed[k],
                r.truth_diagnosed
            ));
        }
    }
    write_atomic(&path.with_extension("csv"), csv.as_bytes())?;
    let md = eval::markdown(&e.rows);
    write_atomic(&path.with_extension("md"), md.as_bytes())?;
    let partial = partial_path(path);
    if partial.exists() {
        std::fs::remove_file(&partial).map_err(|e| Error::io(&partial, e))?;
    }
    Ok(md)
}

/// The comparison table (see [`compare`]).
pub fn compare_markdown(models: &[Evaluated], tallies: &[SetTallies], s: &EvalSettings) -> String {
    let names = eval::dice_names();
    let mut md = format!(
        "# Model comparison: split `{}` unseen (codes fitted at {r}^3, {} iterations), training subjects seen{}\n\n",
        s.split,
        s.fit.iterations,
        if s.largest_component { "; largest component per structure" } else { "" },
        r = s.fit.code_res
    );
    for set in SubjectSet::ALL {
        md.push_str(&format!(
            "## Dice, {set}\n\n| model | architecture | {} |\n|---|---|{}\n",
            names.join(" | "),
            "---|".repeat(names.len())
        ));
        for e in models {
            let sel: Vec<&SubjectDice> = e.rows.iter().filter(|r| r.set == set).collect();
            if sel.is_empty() {
                continue;
            }
            let corrections: &[bool] = if e.has_correction {
                &[false, true]
            } else {
                &[true]
            };
            for &with in corrections {
                let label = if e.has_correction && with {
                    format!("{}+Corr", e.name)
                } else {
                    e.name.clone()
                };
                let cells: Vec<String> = (0..names.len())
                    .map(|c| eval::dice_cell(&sel, c, with))
                    .collect();
                md.push_str(&format!(
                    "| {label} (n={}) | {} | {} |\n",
                    sel.len(),
                    e.architecture,
                    cells.join(" | ")
                ));
            }
        }
        md.push('\n');
    }
    md.push_str("## Topology of the reconstructions\n\n");
    md.push_str("`diagnose` on each reconstruction against the subject's diagnosis (ground truth at the same grid in the last column), ");
    md.push_str("and the VSD analysis (defects missed among the VSD subjects).\n\n");
    md.push_str("| model | set | consistent | consistent without correction | VSD subjects | VSD missed | defect Dice | ground truth consistent |\n");
    md.push_str("|---|---|---|---|---|---|---|---|\n");
    for e in models {
        for set in SubjectSet::ALL {
            let c: Consistency = Consistency::of(&e.rows, set);
            if c.n == 0 {
                continue;
            }
            let pct = |k: usize| format!("{k}/{} ({:.0} %)", c.n, 100.0 * k as f64 / c.n as f64);
            let (nv, dice, missed) = eval::vsd_counts(&e.rows, set, true)
                .map_or(("0".into(), "-".into(), "-".into()), |(n, d, m)| {
                    (n.to_string(), format!("{d:.3}"), m.to_string())
                });
            let without = if e.has_correction {
                pct(c.without_correction)
            } else {
                "-".into()
            };
            md.push_str(&format!(
                "| {} | {set} | {} | {without} | {nv} | {missed} | {dice} | {} |\n",
                e.name,
                pct(c.with_correction),
                pct(c.truth)
            ));
        }
    }
    md.push_str(&defects_markdown(models, tallies));
    md
}

/// A model's [`eval::DefectTally`]s of the seen and the unseen set.
pub type SetTallies = [(SubjectSet, Vec<eval::DefectTally>); 2];

pub fn set_tallies(e: &Evaluated) -> SetTallies {
    SubjectSet::ALL.map(|set| (set, eval::defect_tallies(&e.rows, set)))
}

/// Per defect, reconstructions (with correction) that keep it among the
/// subjects that have it, and `+k` that show it where the subject has not.
pub fn defects_markdown(models: &[Evaluated], tallies: &[SetTallies]) -> String {
    let names: Vec<&str> = Defect::ALL.iter().map(|d| d.name()).collect();
    let mut md = String::from("\n## Defects kept in the reconstructions\n\n");
    md.push_str("Per defect: reconstructions that keep it / subjects that have it; `+k`: reconstructions that show it in a subject without it.\n\n");
    md.push_str(&format!(
        "| model | set | {} |\n|---|---|{}\n",
        names.join(" | "),
        "---|".repeat(names.len())
    ));
    for (e, sets) in models.iter().zip(tallies) {
        for (set, t) in sets {
            if t.iter().all(|t| t.present + t.absent == 0) {
                continue;
            }
            let cells: Vec<String> = t
                .iter()
                .map(|t| {
                    if t.present == 0 {
                        format!("- (+{})", t.added)
                    } else {
                        format!("{}/{} (+{})", t.kept, t.present, t.added)
                    }
                })
                .collect();
            md.push_str(&format!("| {} | {set} | {} |\n", e.name, cells.join(" | ")));
        }
    }
    md
}

/// The per-defect tallies of both sets as JSON.
pub fn defects_json(sets: &SetTallies) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for (set, t) in sets {
        let m: serde_json::Map<String, serde_json::Value> = t
            .iter()
            .map(|t| {
                let v = serde_json::json!({ "present": t.present, "kept": t.kept, "absent": t.absent, "added": t.added });
                (t.defect.name().to_string(), v)
            })
            .collect();
        out.insert(set.to_string(), serde_json::Value::Object(m));
    }
    serde_json::Value::Object(out)
}

/// `chdmesh compare`: every model evaluated on the same data, split, grid
/// and fit settings (a stored `<out>/<name>/eval.json` reused when `reuse`
/// and its key matches); writes `compare.md` and `compare.json` and returns
/// the table and the models.
pub fn compare(
    models: &[PathBuf],
    s: &EvalSettings,
    out: &Path,
    reuse: bool,
) -> Result<(String, Vec<Evaluated>)> {
    let mut names = std::collections::BTreeSet::new();
    for m in models {
        let name = model_name(m);
        if !names.insert(name.clone()) {
            return Err(Error::Invalid(format!(
                "two models named '{name}': the per-model folders under {} would collide",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mut done = Vec::new();
    for m in models {
        let dir = out.join(model_name(m));
        let path = dir.join("eval.json");
        let reused = if reuse {
            reuse_eval(&path, m, s)?
        } else {
            None
        };
        let e = match reused {
            Some(e) => e,
            None => {
                std::fs::create_dir_all(&dir).map_err(|err| Error::io(&dir, err))?;
                let e = evaluate_model(m, s, Some(&path))?;
                write_eval(&path, &e)?;
                e
            }
        };
        done.push(e);
    }
    let tallies: Vec<SetTallies> = done.iter().map(set_tallies).collect();
    let md = compare_markdown(&done, &tallies, s);
    write_atomic(
        &out.join("compare.json"),
        &serde_json::to_vec_pretty(&compare_json(&done, &tallies, s))?,
    )?;
    write_atomic(&out.join("compare.md"), md.as_bytes())?;
    Ok((md, done))
}

fn compare_json(done: &[Evaluated], tallies: &[SetTallies], s: &EvalSettings) -> serde_json::Value {
    serde_json::json!({
        "split": s.split,
        "code_res": s.fit.code_res,
        "models": done.iter().zip(tallies).map(|(e, sets)| serde_json::json!({
            "name": e.name,
            "preset": e.preset,
            "architecture": e.architecture,
            "seen": e.json["seen"],
            "unseen": e.json["unseen"],
            "without_correction": e.json["without_correction"],
            "vsd": e.json["vsd"],
            "diagnosis": e.json["diagnosis"],
            "defects": defects_json(sets),
        })).collect::<Vec<_>>(),
    })
}
