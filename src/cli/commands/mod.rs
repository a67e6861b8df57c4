//! One module per command (or family of commands): its clap arguments
//! beside the runner that reads them.

pub(crate) mod cohort;
pub(crate) mod diagnose;
pub(crate) mod eval;
pub(crate) mod generate;
pub(crate) mod labelmap;
pub(crate) mod mesh;
pub(crate) mod phantom;
pub(crate) mod preview;
pub(crate) mod sample;
pub(crate) mod synth;
pub(crate) mod train;
pub(crate) mod validate;
