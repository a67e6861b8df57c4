//! A model folder's `weights.safetensors` beside the shipped model's
//! `config.json`: the header, its check against the config, and the copy
//! into the network.
#![no_main]
use chdmesh::model::checkpoint;
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

const CONFIG: &[u8] = include_bytes!("../../models/default-model/config.json");

fuzz_target!(|data: &[u8]| {
    let dir = common::scratch().join("model");
    std::fs::create_dir_all(&dir).expect("model folder");
    std::fs::write(dir.join(checkpoint::CONFIG_FILE), CONFIG).expect("config");
    std::fs::write(dir.join(checkpoint::WEIGHTS_FILE), data).expect("weights");
    let _ = checkpoint::load(&dir);
});
