//! STL surfaces, binary or ASCII.
#![no_main]
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::mesh::io;
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let _ = meshio::read_surface(&common::input_file("in.stl", data), LabelConvention::ImageChd);
});
