//! Sweep configs (`chdmesh cohort SWEEP.toml`): parsed and checked whole.
#![no_main]
use chdmesh::cohort::SweepConfig;
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let _ = SweepConfig::load(&common::input_file("sweep.toml", data));
});
