//! `chdmesh eval` and `chdmesh compare`: thin layers over
//! [`crate::model::eval`].

use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::anatomy::Defect;
use crate::model::checkpoint;
use crate::model::eval::{self, Consistency, SubjectDice};

/// What `eval` and `compare` share: the data, the split and the fit.
#[derive(Args, Clone)]
pub struct EvalSettings {
    /// Cohort folder (labels/, diagnosis.csv) the model was trained on.
    #[arg(long)]
    pub data: PathBuf,
    /// Split whose subjects are fitted (unseen).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Evaluate every K-th voxel per axis of each subject's grid.
    #[arg(long, default_value_t = 2)]
    pub grid_step: usize,
    #[arg(long, default_value_t = 260)]
    pub fit_iterations: usize,
    #[arg(long, default_value_t = 32768)]
    pub fit_points: usize,
    /// Nodes per axis of the fitted codes (4 or 8).
    #[arg(long, default_value_t = 4)]
    pub code_res: i64,
    /// At most N subjects of each set.
    #[arg(long)]
    pub max_subjects: Option<usize>,
    /// Evaluate both sets, only the seen ones (training codes, no fitting: the
    /// quick check of a model), or only the unseen ones.
    #[arg(long, value_enum, default_value = "both")]
    pub sets: eval::EvalSets,
    /// Score each structure's largest connected component of the reconstructions
    /// only (the paper's post-processing of islands; default: the raw argmax).
    #[arg(long)]
    pub largest_component: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args)]
pub struct EvalArgs {
    /// Model directory written by `chdmesh train`.
    #[arg(long)]
    pub model: PathBuf,
    #[command(flatten)]
    pub settings: EvalSettings,
    /// Summary JSON ({"seen": {"WH": {"mean", "std"}, ..}, "unseen": ..}); per-subject
    /// rows go to the same name with .csv, the paper-shaped table with .md.
    #[arg(long)]
    pub json: PathBuf,
}

#[derive(Args)]
pub struct CompareArgs {
    /// Model directories (SDF4CHD and baselines), evaluated in this order.
    #[arg(long, num_args = 1.., required = true)]
    pub models: Vec<PathBuf>,
    #[command(flatten)]
    pub settings: EvalSettings,
    /// Output folder: compare.md, compare.json and each model's eval
    /// (<name>/eval.json, .csv, .md).
    #[arg(short = 'o', long, default_value = "compare")]
    pub out: PathBuf,
    /// Reuse a model's <name>/eval.json when it was made from the same weights
    /// and config, data, split, grid and fit settings (an interrupted compare
    /// continues; models may be evaluated apart with `eval --json OUT/<name>/eval.json`).
    #[arg(long)]
    pub reuse: bool,
}

/// One model evaluated: its rows and the eval JSON.
struct Evaluated {
    name: String,
    preset: String,
    architecture: &'static str,
    has_correction: bool,
    rows: Vec<SubjectDice>,
    json: serde_json::Value,
}

/// What an eval JSON must record to stand for a new evaluation of `model`
/// under `s` (see [`CompareArgs::reuse`]).
fn eval_key(model: &Path, s: &EvalSettings) -> Result<serde_json::Value> {
    Ok(serde_json::json!({
        "model_fingerprint": crate::generate::template::model_fingerprint(model)?,
        "data": s.data.display().to_string(),
        "split": s.split,
        "grid_step": s.grid_step,
        "fit": { "iterations": s.fit_iterations, "points": s.fit_points, "code_res": s.code_res, "seed": s.seed },
        "max_subjects": s.max_subjects,
        "sets": s.sets,
        "largest_component": s.largest_component,
    }))
}

/// A previous evaluation of `model` under `s` from `path`, if its key
/// matches; `None` (it is redone) when absent or made otherwise.
fn reuse_eval(path: &Path, model: &Path, s: &EvalSettings) -> Result<Option<Evaluated>> {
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

fn model_name(model: &Path) -> String {
    model.file_name().map_or_else(
        || model.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

fn evaluate_model(model: &Path, s: &EvalSettings) -> Result<Evaluated> {
    let key = eval_key(model, s)?;
    let m = checkpoint::load(model)?;
    let opts = eval::EvalOptions {
        split: s.split.clone(),
        fit: crate::model::fit::FitOptions {
            iterations: s.fit_iterations,
            points: s.fit_points,
            code_res: s.code_res,
            seed: s.seed,
            ..Default::default()
        },
        grid_step: s.grid_step,
        max_subjects: s.max_subjects,
        sets: s.sets,
        largest_component: s.largest_component,
    };
    let rows = eval::evaluate(&m, &s.data, &opts, &|r| {
        eprintln!(
            "eval {}: {} ({}, {}): WH {:.3}, diagnosed {} ({:.1} s)",
            model.display(),
            r.subject,
            r.set,
            r.diagnosis,
            r.with_correction[7],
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

/// Writes `json` and, beside it, the per-subject CSV and the Markdown table.
fn write_eval(path: &Path, e: &Evaluated) -> Result<String> {
    crate::fsutil::write_atomic(path, &serde_json::to_vec_pretty(&e.json)?)?;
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
    crate::fsutil::write_atomic(&path.with_extension("csv"), csv.as_bytes())?;
    let md = eval::markdown(&e.rows);
    crate::fsutil::write_atomic(&path.with_extension("md"), md.as_bytes())?;
    Ok(md)
}

pub fn run_eval(a: EvalArgs) -> Result<ExitCode> {
    let clock = Instant::now();
    // Made before the (long) evaluation, so that a bad path fails at once.
    if let Some(dir) = a.json.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    }
    let e = evaluate_model(&a.model, &a.settings)?;
    print!("{}", write_eval(&a.json, &e)?);
    println!(
        "{} subjects in {:.0} s; wrote {} (.csv, .md)",
        e.rows.len(),
        clock.elapsed().as_secs_f64(),
        a.json.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The comparison table (see [`run_compare`]).
fn compare_markdown(models: &[Evaluated], tallies: &[SetTallies], s: &EvalSettings) -> String {
    let names = eval::dice_names();
    let mut md = format!(
        "# Model comparison: split `{}` unseen (codes fitted at {r}^3, {} iterations), training subjects seen{}\n\n",
        s.split,
        s.fit_iterations,
        if s.largest_component { "; largest component per structure" } else { "" },
        r = s.code_res
    );
    for set in ["seen", "unseen"] {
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
        for set in ["seen", "unseen"] {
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
type SetTallies = [(&'static str, Vec<eval::DefectTally>); 2];

fn set_tallies(e: &Evaluated) -> Result<SetTallies> {
    Ok([
        ("seen", eval::defect_tallies(&e.rows, "seen")?),
        ("unseen", eval::defect_tallies(&e.rows, "unseen")?),
    ])
}

/// Per defect, reconstructions (with correction) that keep it among the
/// subjects that have it, and `+k` that show it where the subject has not.
fn defects_markdown(models: &[Evaluated], tallies: &[SetTallies]) -> String {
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
fn defects_json(sets: &SetTallies) -> serde_json::Value {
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
/// and fit settings; one Markdown/JSON table.
pub fn run_compare(a: CompareArgs) -> Result<ExitCode> {
    let clock = Instant::now();
    let mut names = std::collections::BTreeSet::new();
    for m in &a.models {
        let name = model_name(m);
        if !names.insert(name.clone()) {
            bail!(
                "two models named '{name}': the per-model folders under {} would collide",
                a.out.display()
            );
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| crate::Error::io(&a.out, e))?;
    let mut done = Vec::new();
    for m in &a.models {
        let dir = a.out.join(model_name(m));
        let path = dir.join("eval.json");
        let reused = if a.reuse {
            reuse_eval(&path, m, &a.settings)?
        } else {
            None
        };
        let e = match reused {
            Some(e) => e,
            None => {
                let e = evaluate_model(m, &a.settings)?;
                std::fs::create_dir_all(&dir).map_err(|err| crate::Error::io(&dir, err))?;
                write_eval(&path, &e)?;
                e
            }
        };
        done.push(e);
    }
    let tallies = done.iter().map(set_tallies).collect::<Result<Vec<_>>>()?;
    let md = compare_markdown(&done, &tallies, &a.settings);
    let json = serde_json::json!({
        "split": a.settings.split,
        "code_res": a.settings.code_res,
        "models": done.iter().zip(&tallies).map(|(e, sets)| serde_json::json!({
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
    });
    crate::fsutil::write_atomic(
        &a.out.join("compare.json"),
        &serde_json::to_vec_pretty(&json)?,
    )?;
    crate::fsutil::write_atomic(&a.out.join("compare.md"), md.as_bytes())?;
    print!("{md}");
    println!(
        "{} models in {:.0} s; wrote {}/compare.md, compare.json",
        done.len(),
        clock.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
