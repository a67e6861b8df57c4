//! VTK XML: the same bytes as a `.vtp` surface and as a `.vtu` volume.
#![no_main]
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::mesh::io;
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let _ = meshio::read_surface(&common::input_file("in.vtp", data), LabelConvention::ImageChd);
    let _ = meshio::read_volume(&common::input_file("in.vtu", data));
});
