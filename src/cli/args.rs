//! Arguments that several commands share.

use anyhow::Result;
use clap::Args;
use std::path::Path;

use crate::base::anatomy::LabelConvention;
use crate::labelmap::{nifti, LabelMap};

#[derive(Args, Clone)]
pub struct LabelsArg {
    /// Label convention of the input file: imagechd (1 LV 2 RV 3 LA 4 RA 5 Myo 6 Ao 7 PA),
    /// mmwhs (1 Myo 2 LA 3 LV 4 RA 5 RV 6 Ao 7 PA) or mmwhs-raw (205/420/500/550/600/820/850).
    #[arg(long, default_value = "imagechd")]
    pub labels: LabelConvention,
}

impl LabelsArg {
    pub fn read(&self, path: &Path) -> Result<LabelMap> {
        Ok(nifti::read_label_map(path, self.labels)?)
    }
}
