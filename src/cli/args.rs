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

/// The solver exports `mesh`, `generate`, `interpolate` and `fit --mesh`
/// take, one set of flags (sweeps: the `[outputs]` keys of the same names).
#[derive(Args, Clone, Debug, Default)]
pub struct ExportArgs {
    /// Also write one binary STL per structure.
    #[arg(long)]
    pub stl: bool,
    /// Also write the svMultiPhysics mesh-complete layout per structure.
    #[arg(long)]
    pub svmp: bool,
    /// Also write `mesh.msh` (Gmsh 4.1, physical groups by structure and
    /// patch; conforming volumes).
    #[arg(long)]
    pub gmsh: bool,
    /// Also write rule-based fibres on the myocardium (`fibres.vtu`, and
    /// `FIB_DIR` files under `svmp/solid/` with --svmp; conforming volumes).
    #[arg(long)]
    pub fibres: bool,
    /// Also write openCARP files (`opencarp/`: .pts in um, .elem, .lon,
    /// .surf per patch, apex.vtx; computes the fibres; conforming volumes).
    #[arg(long)]
    pub opencarp: bool,
    /// How the fibres turn through the wall: linear (helix and sheet angles linear in
    /// depth, as the rule states) or bayer (Bayer et al.'s algorithm as written, as
    /// fenicsx-ldrb: 30 degrees mid-wall for +60/-60).
    #[arg(long, value_enum, default_value_t = crate::mesh::io::FibreRule::Linear, value_name = "RULE")]
    pub fibre_rule: crate::mesh::io::FibreRule,
}

impl ExportArgs {
    pub fn outputs(&self) -> crate::mesh::io::OutputOptions {
        crate::mesh::io::OutputOptions {
            stl: self.stl,
            svmp: self.svmp,
            gmsh: self.gmsh,
            opencarp: self.opencarp,
            fibres: self.fibres,
            fibre_rule: self.fibre_rule,
        }
    }
}

/// The flag of each library option name a command takes under another
/// name (an options field or a sweep key); the others are the flag's own.
const FLAGS: &[(&str, &str)] = &[
    ("target_edge_mm", "--target-edge"),
    ("smooth_mm", "--smooth-mm"),
    ("taubin_iterations", "--taubin"),
    ("coarse", "--coarse"),
    ("levels", "--levels"),
    ("svmp", "--svmp"),
    ("gmsh", "--gmsh"),
    ("fibres", "--fibres"),
    ("opencarp", "--opencarp"),
    ("raster_spacing_mm", "--raster-spacing"),
];

fn flag(option: &str) -> String {
    FLAGS.iter().find(|(o, _)| *o == option).map_or_else(
        || format!("--{}", option.replace('_', "-")),
        |f| f.1.to_string(),
    )
}

/// A library message as the command line says it: the library names an
/// option as `name` (its options field or sweep key), the command line by
/// its flag.
pub fn with_flags(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(start) = rest.find('`') {
        let (before, tail) = rest.split_at(start);
        out.push_str(before);
        let name_end = tail[1..].find('`').map(|e| e + 1);
        match name_end.filter(|&e| is_option_name(&tail[1..e])) {
            Some(e) => {
                out.push_str(&flag(&tail[1..e]));
                rest = &tail[e + 1..];
            }
            None => {
                out.push('`');
                rest = &tail[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

/// A snake_case identifier, as option fields and sweep keys are.
fn is_option_name(s: &str) -> bool {
    s.starts_with(|c: char| c.is_ascii_lowercase())
        && s.chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
}

/// A library error as the command line says it: an option's or export's
/// library name becomes its flag.
pub fn in_flags(e: crate::Error) -> anyhow::Error {
    use crate::Error::*;
    match e {
        OutOfRange {
            option,
            value,
            range,
            unit,
        } => anyhow::anyhow!(
            "{} must be {} to {} {unit} (got {value})",
            flag(option),
            range.0,
            range.1
        ),
        ExportNeedsVolume {
            export,
            needs,
            builds,
        } => anyhow::anyhow!(
            "{} needs {needs} (--volume conforming), and this run builds {builds}",
            flag(export)
        ),
        e => e.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::with_flags;

    #[test]
    fn option_names_become_flags_and_other_quotes_stay() {
        assert_eq!(
            with_flags("lower `smooth_mm` or `raster_spacing_mm`; `n` and `fov_mm`"),
            "lower --smooth-mm or --raster-spacing; --n and --fov-mm"
        );
        assert_eq!(
            with_flags("`a.nii.gz` and `Foo`, `open"),
            "`a.nii.gz` and `Foo`, `open"
        );
        assert_eq!(with_flags("`labels` imagechd"), "--labels imagechd");
    }
}
