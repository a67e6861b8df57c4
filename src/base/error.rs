//! The crate's error type. Every error that concerns a file names the file
//! and the cause, so that a user running a cohort from a script can act on it.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write. (The OS error is
    /// part of the message, not a chained source, so it is printed once.)
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A file was read but its content is not acceptable.
    #[error("{}: {reason}", path.display())]
    Format { path: PathBuf, reason: String },
    /// A string given by the user (type name, option) could not be parsed.
    #[error("{0}")]
    Parse(String),
    /// Arguments or data that are well-formed but cannot be used.
    #[error("{0}")]
    Invalid(String),
    /// An option's value outside its one range. `option` is the library's
    /// name for it (an options field or a sweep config key); the CLI names
    /// its flag instead.
    #[error("{option} must be {} to {} {unit} (got {value})", range.0, range.1)]
    OutOfRange {
        option: &'static str,
        value: f64,
        range: (f64, f64),
        unit: &'static str,
    },
    /// A map whose heart the similarity placement would have to scale
    /// beyond its range to the model's type template (a wrong voxel
    /// spacing, most likely). Volumes in mL.
    #[error(
        "the map's heart ({have_ml:.1} mL) would need scaling by x{needed:.3} to the model's \
         {diagnosis} template ({want_ml:.1} mL), outside the x{} to x{} that similarity placement \
         allows (a neonate's heart to an adult's dilated one): check the map's voxel spacing",
        range.0,
        range.1
    )]
    ScaleOutOfReach {
        have_ml: f64,
        want_ml: f64,
        needed: f64,
        range: (f64, f64),
        diagnosis: String,
    },
    /// The flow pushed points far outside the model's cube (in half
    /// extents from its centre): the checkpoint or the code is broken.
    #[error(
        "the flow pushed {beyond} of {of} vertices beyond {limit} half extents of the model's cube \
         (farthest {farthest:e}): its weights are not a trained flow, or the shape code is far \
         outside the training codes"
    )]
    FlowDiverged {
        beyond: usize,
        of: usize,
        farthest: f64,
        limit: f64,
    },
    /// An export was asked for that the run's volume cannot give (`export`
    /// is the output option's name).
    #[error("the {export} export needs {needs}, and this run builds {builds}")]
    ExportNeedsVolume {
        export: &'static str,
        needs: &'static str,
        builds: &'static str,
    },
    /// A passage asked to be open between two pools that do not touch in
    /// the map, so there is no interface to open.
    #[error(
        "the passage {passage} cannot be opened: {a} and {b} do not touch in the map \
         ({contact_mm2:.1} mm^2 of contact)"
    )]
    PassageWithoutContact {
        passage: String,
        a: &'static str,
        b: &'static str,
        contact_mm2: f64,
    },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Encoding a record or report (values built in memory) as JSON.
impl From<serde_json::Error> for Error {
    fn from(e: serde_json::Error) -> Error {
        Error::Invalid(format!("cannot encode JSON: {e}"))
    }
}

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }
    pub fn format(path: &Path, reason: impl Into<String>) -> Error {
        Error::Format {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    /// `Ok` when `value` is finite and within `range` (both ends included),
    /// else [`Error::OutOfRange`].
    pub fn check_range(
        option: &'static str,
        value: f64,
        range: (f64, f64),
        unit: &'static str,
    ) -> Result<()> {
        if value.is_finite() && value >= range.0 && value <= range.1 {
            return Ok(());
        }
        Err(Error::OutOfRange {
            option,
            value,
            range,
            unit,
        })
    }
}
