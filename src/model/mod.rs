//! The SDF4CHD model: training samples from label maps, the networks
//! (libtorch through tch), training, checkpoints, type templates.

pub mod checkpoint;
pub mod compare;
pub mod config;
pub mod contacts;
pub mod eval;
pub mod fit;
pub mod network;
pub mod optim;
pub mod samples;
pub mod settings;
pub mod template;
pub mod train;
