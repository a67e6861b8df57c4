//! NIfTI-1 label maps, plain or gzip (chosen by the gzip magic, as a user's
//! file would be named).
#![no_main]
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::labelmap::nifti;
use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let name = if data.starts_with(&[0x1f, 0x8b]) { "in.nii.gz" } else { "in.nii" };
    let path = common::input_file(name, data);
    let _ = nifti::read_header(&path);
    let _ = nifti::read_label_map(&path, LabelConvention::ImageChd);
});
