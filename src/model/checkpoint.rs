//! Model directories (checkpoints): everything needed to rebuild a trained
//! SDF4CHD model, evaluate it, or resume its training bit for bit.
//!
//! A model directory holds
//! - `weights.safetensors`: the VarStore, i.e. the network variables
//!   (`type.*`, `shape.*`, see [`crate::model::network`]) and the
//!   auto-decoder's latent codes `codes.z_s` and `codes.z_ds`, each
//!   `[subjects, z_s_dim, R, R, R]`, row `i` belonging to `subjects[i]` of
//!   the config;
//! - `optimizer.safetensors`: the Adam moments `m.<variable>` and
//!   `v.<variable>` of every variable (the per-group step counts are in
//!   the config), so that resuming reproduces the uninterrupted run;
//! - `config.json`: a [`ModelConfig`] (network sizes, orders, the cube
//!   mapping, the training-data fingerprint, training settings, versions,
//!   the completed step);
//! - `train_log.csv`: the per-step loss log up to this checkpoint.
//!
//! [`save`] writes the directory atomically: everything goes into a
//! temporary sibling directory first; only when that is complete is the
//! previous directory moved aside, the new one renamed into place and the
//! old one deleted. An interruption therefore leaves either the old or the
//! new checkpoint (in the instant between the two renames, the old one
//! under `.<name>.old-<pid>`).
//!
//! [`save`] only ever replaces an empty directory or a model directory (one
//! with `config.json`), never another folder.
//!
//! [`load`] never panics on bad input: a missing or unparsable config, a
//! truncated or foreign weights file, variables of the wrong shape (e.g.
//! weights of another preset) are errors naming the file.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::nn::{self, VarStore};
use tch::{Device, Kind, Tensor};

use crate::base::anatomy::{CubeMapping, Defect, Structure};
use crate::base::fsutil::{write_atomic, write_dir_atomically, ExistingDir};
use crate::model::config::{NetworkConfig, PRESETS};
use crate::model::network::{weight_count_lower_bound, Sdf4chd};
use crate::model::settings::TrainSettings;
use crate::{Error, Result};

pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const CONFIG_FILE: &str = "config.json";
pub const LOG_FILE: &str = "train_log.csv";
/// Version of the model-directory format.
pub const FORMAT_VERSION: u32 = 1;
/// VarStore sub-path of the latent codes.
pub const CODES_PATH: &str = "codes";
/// Optimiser group of the latent codes (after the network's type and shape groups).
pub const CODES_GROUP: usize = 2;
/// The tch version the crate is pinned to (Cargo.toml).
pub const TCH_VERSION: &str = "0.27.0";

/// `config.json` of a model directory.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ModelConfig {
    pub format_version: u32,
    /// Name of the network preset (also `network.preset`).
    pub preset: String,
    pub network: NetworkConfig,
    /// Occupancy channel order (structure names).
    pub structures: Vec<String>,
    /// Diagnosis-vector order (defect names).
    pub diagnosis_order: Vec<String>,
    /// The one mm <-> cube mapping of the training cohort.
    pub mapping: CubeMapping,
    /// SHA-256 (hex) over the sorted `subject \t label-file SHA-256 \t
    /// diagnosis` lines of the training subjects.
    pub data_fingerprint: String,
    /// Training subjects in code order (row i of the code tensors).
    pub subjects: Vec<String>,
    /// Their diagnoses (type strings), same order.
    pub diagnoses: Vec<String>,
    pub train: TrainSettings,
    pub command_line: Vec<String>,
    pub seed: u64,
    pub crate_version: String,
    pub tch_version: String,
    /// Completed training steps (pretraining not counted).
    pub step: usize,
    /// Adam step count per optimiser group (type, shape, codes).
    pub adam_steps: [u64; 3],
    /// A fine-tuned model: the model its weights and codes started from
    /// (absent for a model trained from a fresh initialisation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<InitFrom>,
}

/// The lineage of a fine-tuned model: the run it started from, as that
/// run's config recorded it (its own parent included), so that the whole
/// recipe stays in the model's `config.json`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct InitFrom {
    /// The parent model directory, as given on the command line.
    pub path: String,
    /// The parent's completed steps.
    pub step: usize,
    pub train: TrainSettings,
    pub command_line: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<Box<InitFrom>>,
}

impl InitFrom {
    pub fn of(path: &Path, parent: &ModelConfig) -> InitFrom {
        InitFrom {
            path: path.display().to_string(),
            step: parent.step,
            train: parent.train.clone(),
            command_line: parent.command_line.clone(),
            init_from: parent.init_from.clone().map(Box::new),
        }
    }
}

impl ModelConfig {
    /// The fixed orders of this crate (structures, defects).
    pub fn orders() -> (Vec<String>, Vec<String>) {
        (
            Structure::ALL
                .iter()
                .map(|s| s.name().to_string())
                .collect(),
            Defect::ALL.iter().map(|d| d.name().to_string()).collect(),
        )
    }
}

/// A model rebuilt from a directory.
pub struct LoadedModel {
    pub vs: VarStore,
    pub model: Sdf4chd,
    /// `[subjects, z_s_dim, R, R, R]`, shared with `vs`.
    pub z_s: Tensor,
    pub z_ds: Tensor,
    pub config: ModelConfig,
    /// Adam moments by name (`m.<var>`, `v.<var>`), when the directory has them.
    pub optimizer: Option<HashMap<String, Tensor>>,
    /// The training log saved with the checkpoint (empty when absent).
    pub log: String,
    /// [`fingerprint`] of the directory it was loaded from.
    pub fingerprint: String,
    /// The directory it was loaded from (parallel workers load their own
    /// copy: tensors are not `Sync`).
    pub dir: PathBuf,
}

/// Builds a fresh VarStore (CPU) with the network and zero code tensors for
/// `subjects` shapes.
pub fn build(cfg: &NetworkConfig, subjects: usize) -> Result<(VarStore, Sdf4chd, Tensor, Tensor)> {
    let vs = VarStore::new(Device::Cpu);
    let model = Sdf4chd::new(&vs.root(), cfg)?;
    let r = cfg.latent_res;
    let shape = [subjects as i64, cfg.z_s_dim, r, r, r];
    let codes = vs.root().set_group(CODES_GROUP) / CODES_PATH;
    let z_s = codes.var("z_s", &shape, nn::Init::Const(0.0));
    let z_ds = codes.var("z_ds", &shape, nn::Init::Const(0.0));
    Ok((vs, model, z_s, z_ds))
}

fn tch_err(path: &Path, e: tch::TchError) -> Error {
    Error::format(path, readable_tch_error(&e.to_string()))
}

/// tch prints safetensors failures as the crate's enum names
/// (`safetensors error PATH: HeaderTooSmall`); this says what they mean.
pub fn readable_tch_error(message: &str) -> String {
    const MEANINGS: [(&str, &str); 7] = [
        ("HeaderTooSmall", "the file is too small for a safetensors header (empty, truncated or not a safetensors file)"),
        ("HeaderTooLarge", "the header length it announces is larger than allowed (corrupt, or not a safetensors file)"),
        ("InvalidHeaderStart", "the header does not start as safetensors JSON (not a safetensors file)"),
        ("InvalidHeaderDeserialization", "the header is not valid safetensors JSON"),
        ("InvalidHeader", "the header is not valid safetensors JSON"),
        ("MetadataIncompleteBuffer", "the tensor data are shorter than the header says (truncated)"),
        ("InvalidOffset", "a tensor's offsets do not match the data (corrupt)"),
    ];
    match MEANINGS.iter().find(|(name, _)| message.contains(name)) {
        Some((name, meaning)) if message.contains("safetensors") => {
            format!("{meaning} (safetensors: {name})")
        }
        _ => message.to_string(),
    }
}

/// Writes the model directory `dir` atomically (see the module docs).
/// `optimizer` are named tensors (Adam moments) for `optimizer.safetensors`.
pub fn save(
    dir: &Path,
    vs: &VarStore,
    config: &ModelConfig,
    optimizer: &[(String, Tensor)],
    log: &str,
) -> Result<()> {
    // A folder that holds something other than a model is never replaced.
    let not_a_model = |d: &Path| -> Result<()> {
        if d.join(CONFIG_FILE).is_file() || is_empty_dir(d) {
            return Ok(());
        }
        Err(Error::Invalid(format!(
            "{} exists and is not a model directory (no {CONFIG_FILE}): not replacing it",
            d.display()
        )))
    };
    let existing = ExistingDir::Replace {
        check: Some(&not_a_model),
    };
    write_dir_atomically(dir, existing, |tmp| {
        let w = tmp.join(WEIGHTS_FILE);
        vs.save(&w).map_err(|e| tch_err(&w, e))?;
        if !optimizer.is_empty() {
            let o = tmp.join(OPTIMIZER_FILE);
            Tensor::write_safetensors(optimizer, &o).map_err(|e| tch_err(&o, e))?;
        }
        let json = serde_json::to_vec_pretty(config)
            .map_err(|e| Error::Invalid(format!("cannot encode config: {e}")))?;
        write_atomic(&tmp.join(CONFIG_FILE), &json)?;
        write_atomic(&tmp.join(LOG_FILE), log.as_bytes())
    })
}

fn is_empty_dir(dir: &Path) -> bool {
    fs::read_dir(dir)
        .map(|mut d| d.next().is_none())
        .unwrap_or(false)
}

/// Reads `config.json` of a model directory.
pub fn read_config(dir: &Path) -> Result<ModelConfig> {
    let path = dir.join(CONFIG_FILE);
    if !path.is_file() {
        return Err(Error::format(
            dir,
            format!("not a model directory: {CONFIG_FILE} is missing"),
        ));
    }
    let text = fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let cfg: ModelConfig = serde_json::from_str(&text)
        .map_err(|e| Error::format(&path, format!("cannot parse: {e}")))?;
    if cfg.format_version != FORMAT_VERSION {
        return Err(Error::format(
            &path,
            format!(
                "model format version {} (this build reads {FORMAT_VERSION})",
                cfg.format_version
            ),
        ));
    }
    cfg.network
        .validate()
        .map_err(|e| Error::format(&path, e.to_string()))?;
    let (structures, defects) = ModelConfig::orders();
    if cfg.structures != structures || cfg.diagnosis_order != defects {
        return Err(Error::format(
            &path,
            format!(
                "structure order {:?} / diagnosis order {:?} differ from this build's {structures:?} / {defects:?}",
                cfg.structures, cfg.diagnosis_order
            ),
        ));
    }
    if cfg.subjects.is_empty() || cfg.subjects.len() != cfg.diagnoses.len() {
        return Err(Error::format(
            &path,
            format!(
                "{} subjects but {} diagnoses",
                cfg.subjects.len(),
                cfg.diagnoses.len()
            ),
        ));
    }
    Ok(cfg)
}

fn shapes_of(vs: &VarStore) -> BTreeMap<String, Vec<i64>> {
    vs.variables()
        .into_iter()
        .map(|(k, t)| (k, t.size()))
        .collect()
}

/// The presets whose network variables (codes aside) have exactly these shapes.
fn presets_matching(found: &BTreeMap<String, Vec<i64>>) -> Vec<&'static str> {
    PRESETS
        .iter()
        .copied()
        .filter(|p| {
            let vs = VarStore::new(Device::Cpu);
            let Ok(cfg) = NetworkConfig::from_preset(p) else {
                return false;
            };
            if Sdf4chd::new(&vs.root(), &cfg).is_err() {
                return false;
            }
            let want = shapes_of(&vs);
            let have: BTreeMap<&String, &Vec<i64>> = found
                .iter()
                .filter(|(k, _)| !k.starts_with(&format!("{CODES_PATH}.")))
                .collect();
            want.len() == have.len() && want.iter().all(|(k, s)| have.get(k) == Some(&s))
        })
        .collect()
}

fn read_named(path: &Path) -> Result<HashMap<String, Tensor>> {
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    let file = SafeTensors::deserialize(&bytes).map_err(|e| safetensors_err(path, e))?;
    named_tensors(path, &file)
}

/// The tensors of a parsed safetensors file, copied into tch.
fn named_tensors(path: &Path, file: &SafeTensors) -> Result<HashMap<String, Tensor>> {
    file.tensors()
        .into_iter()
        .map(|(name, view)| Ok((name, Tensor::try_from(view).map_err(|e| tch_err(path, e))?)))
        .collect()
}

fn safetensors_err(path: &Path, e: safetensors::SafeTensorError) -> Error {
    Error::format(
        path,
        readable_tch_error(&format!("safetensors error: {e:?}")),
    )
}

/// Refuses, before the network is built, a config whose network holds more
/// weights than the file has values (a corrupt or hand-edited config.json
/// would otherwise allocate gigabytes first): the Linear weights
/// ([`weight_count_lower_bound`]) and the two code grids.
fn check_network_fits(wpath: &Path, config: &ModelConfig, weights: &SafeTensors) -> Result<()> {
    let net = &config.network;
    let r = net.latent_res.max(0) as u128;
    let codes = 2 * config.subjects.len() as u128 * net.z_s_dim.max(0) as u128 * r * r * r;
    let needed = weight_count_lower_bound(net) + codes;
    let held: u128 = weights
        .tensors()
        .iter()
        .map(|(_, v)| v.shape().iter().map(|&d| d as u128).product::<u128>())
        .sum();
    if needed > held {
        let shapes: BTreeMap<String, Vec<i64>> = weights
            .tensors()
            .into_iter()
            .map(|(k, v)| (k, v.shape().iter().map(|&d| d as i64).collect()))
            .collect();
        return Err(Error::format(
            wpath,
            format!(
                "{CONFIG_FILE} describes a network of at least {needed} values, but the file \
                 holds {held}: the weights do not fit the config (preset '{}'; a corrupt or \
                 hand-edited {CONFIG_FILE}?); {}",
                config.preset,
                preset_hint(&shapes)
            ),
        ));
    }
    Ok(())
}

/// Which presets weights of these shapes would fit, in words.
fn preset_hint(found: &BTreeMap<String, Vec<i64>>) -> String {
    match presets_matching(found).as_slice() {
        [] => "they match no known preset".to_string(),
        ps => format!("they match preset '{}'", ps.join("' / '")),
    }
}

/// Loads a model directory (see the module docs for what is checked).
pub fn load(dir: &Path) -> Result<LoadedModel> {
    let config = read_config(dir)?;
    let wpath = dir.join(WEIGHTS_FILE);
    if !wpath.is_file() {
        return Err(Error::format(
            dir,
            format!("not a complete model directory: {WEIGHTS_FILE} is missing"),
        ));
    }
    let wbytes = fs::read(&wpath).map_err(|e| Error::io(&wpath, e))?;
    let weights = SafeTensors::deserialize(&wbytes).map_err(|e| safetensors_err(&wpath, e))?;
    check_network_fits(&wpath, &config, &weights)?;
    let (vs, model, z_s, z_ds) = build(&config.network, config.subjects.len())?;
    let found = named_tensors(&wpath, &weights)?;
    drop(wbytes);
    let expected = vs.variables();
    check_weights(&wpath, &config, &found, &expected)?;
    let mut names: Vec<&String> = expected.keys().collect();
    names.sort();
    tch::no_grad(|| -> Result<()> {
        for name in &names {
            let mut var = expected[*name].shallow_clone();
            var.f_copy_(&found[*name]).map_err(|e| tch_err(&wpath, e))?;
        }
        Ok(())
    })?;
    let opath = dir.join(OPTIMIZER_FILE);
    let optimizer = if opath.is_file() {
        Some(read_moments(&opath, &expected)?)
    } else {
        None
    };
    let log = fs::read_to_string(dir.join(LOG_FILE)).unwrap_or_default();
    Ok(LoadedModel {
        vs,
        model,
        z_s,
        z_ds,
        config,
        optimizer,
        log,
        fingerprint: fingerprint(dir)?,
        dir: dir.to_path_buf(),
    })
}

/// Every network variable is in the weights file, with its shape and as
/// Float, and the file has nothing else; a mismatch names the presets the
/// weights would fit.
fn check_weights(
    wpath: &Path,
    config: &ModelConfig,
    found: &HashMap<String, Tensor>,
    expected: &HashMap<String, Tensor>,
) -> Result<()> {
    let found_shapes: BTreeMap<String, Vec<i64>> =
        found.iter().map(|(k, t)| (k.clone(), t.size())).collect();
    let mut names: Vec<&String> = expected.keys().collect();
    names.sort();
    let mismatch = |what: String| -> Error {
        let hint = preset_hint(&found_shapes);
        Error::format(
            wpath,
            format!(
                "{what}: the weights do not fit {CONFIG_FILE}'s network (preset '{}'); {hint}",
                config.preset
            ),
        )
    };
    for name in &names {
        let var = &expected[*name];
        let Some(src) = found.get(*name) else {
            return Err(mismatch(format!("variable '{name}' is missing")));
        };
        if src.size() != var.size() {
            return Err(mismatch(format!(
                "variable '{name}' has shape {:?}, expected {:?}",
                src.size(),
                var.size()
            )));
        }
        if src.kind() != Kind::Float {
            return Err(Error::format(
                wpath,
                format!("variable '{name}' is {:?}, expected Float", src.kind()),
            ));
        }
    }
    if let Some(extra) = found.keys().find(|k| !expected.contains_key(*k)) {
        return Err(mismatch(format!("unexpected variable '{extra}'")));
    }
    Ok(())
}

/// The Adam moments of `opath`, each checked against its variable.
fn read_moments(
    opath: &Path,
    expected: &HashMap<String, Tensor>,
) -> Result<HashMap<String, Tensor>> {
    let moments = read_named(opath)?;
    let mut names: Vec<&String> = expected.keys().collect();
    names.sort();
    for name in &names {
        for prefix in ["m", "v"] {
            let key = format!("{prefix}.{name}");
            match moments.get(&key) {
                Some(t) if t.size() == expected[*name].size() && t.kind() == Kind::Float => {}
                Some(t) => {
                    return Err(Error::format(
                        opath,
                        format!(
                            "'{key}' has shape {:?}, expected {:?}",
                            t.size(),
                            expected[*name].size()
                        ),
                    ))
                }
                None => return Err(Error::format(opath, format!("'{key}' is missing"))),
            }
        }
    }
    Ok(moments)
}

/// The identity of a model directory's weights and config: SHA-256 (hex)
/// over each file's length (u64, little endian) and bytes.
pub fn fingerprint(dir: &Path) -> Result<String> {
    let mut h = Sha256::new();
    for name in [WEIGHTS_FILE, CONFIG_FILE] {
        let p = dir.join(name);
        let bytes = fs::read(&p).map_err(|e| Error::io(&p, e))?;
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Maps `items` on `workers` threads, each with its own copy of the model in
/// `dir`: tensors are not `Sync`, so a loaded model cannot be shared, and
/// each worker loads one once for all the items of its split. `f` gets the
/// worker's model (or why it could not be loaded) and an item; the results
/// keep the items' order.
pub fn par_map_with_model<T: Sync, R: Send>(
    dir: &Path,
    workers: usize,
    items: &[T],
    f: impl Fn(std::result::Result<&LoadedModel, &str>, &T) -> R + Sync,
) -> Result<Vec<R>> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .build()
        .map_err(|e| Error::Invalid(format!("cannot start {workers} worker threads: {e}")))?;
    Ok(pool.install(|| {
        items
            .par_iter()
            .map_init(
                || load(dir).map_err(|e| e.to_string()),
                |model, item| f(model.as_ref().map_err(String::as_str), item),
            )
            .collect()
    }))
}
