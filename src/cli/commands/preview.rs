//! `chdmesh preview`: three orthogonal slices of a label map, optionally over an image.

use crate::cli::LabelsArg;
use crate::diagnose;
use crate::labelmap::{nifti, LabelMap};
use crate::picture::slices;
use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
pub(crate) struct PreviewArgs {
    file: PathBuf,
    #[command(flatten)]
    labels: LabelsArg,
    /// Output PNG.
    #[arg(long, short)]
    output: PathBuf,
    /// Title line (default: the file name and its diagnosis).
    #[arg(long)]
    title: Option<String>,
    /// An image on the label map's grid (e.g. from synth-image), drawn as a grey
    /// underlay with the structures as outlines.
    #[arg(long)]
    image: Option<PathBuf>,
    /// Grey window of the underlay, LEVEL,WIDTH (default: 150,900 for HU images,
    /// else the 1st to 99th percentile).
    #[arg(long, value_name = "LEVEL,WIDTH", allow_hyphen_values = true)]
    window: Option<String>,
}

pub(crate) fn run_preview(a: PreviewArgs) -> Result<ExitCode> {
    let png = a
        .output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !png {
        bail!(
            "{}: previews are PNG files; name the output *.png",
            a.output.display()
        );
    }
    let inputs: Vec<&std::path::Path> = std::iter::once(a.file.as_path())
        .chain(a.image.as_deref())
        .collect();
    crate::base::fsutil::refuse_input_as_output(&inputs, &a.output)?;
    let map = a.labels.read(&a.file)?;
    let title = match a.title {
        Some(t) => t,
        None => {
            let d = diagnose::read_heart(&map);
            let name = a
                .file
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned());
            format!("{name}  diagnosis: {d}")
        }
    };
    match &a.image {
        Some(path) => {
            let underlay = read_underlay(path, &map, a.window.as_deref())?;
            slices::write_preview_with_underlay(&a.output, &map, &underlay, &title)?;
        }
        None => slices::write_preview(&a.output, &map, &title)?,
    }
    outln!("wrote {}", a.output.display());
    Ok(ExitCode::SUCCESS)
}

/// The image at `path` as a grey underlay of `map`: the same grid and
/// affine (to f32 precision, as both come from NIfTI headers) are required.
fn read_underlay(path: &Path, map: &LabelMap, window: Option<&str>) -> Result<slices::Underlay> {
    let (hdr, values) = nifti::read_values(path)?;
    let affine = hdr.affine_mm();
    let close = (0..3).all(|r| {
        (0..4).all(|c| {
            (affine[(r, c)] - map.affine[(r, c)]).abs() <= 1e-4 * (1.0 + map.affine[(r, c)].abs())
        })
    });
    if hdr.dims != map.dims || !close {
        bail!(
            "{}: the image's grid {:?} and affine differ from the label map's {:?}: an underlay must share the map's grid",
            path.display(),
            hdr.dims,
            map.dims
        );
    }
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    let (lo, hi) = match window {
        Some(w) => parse_window(w)?,
        None => slices::default_window(&values),
    };
    Ok(slices::Underlay { values, lo, hi })
}

/// `LEVEL,WIDTH` -> the grey range.
fn parse_window(w: &str) -> Result<(f32, f32)> {
    let parts: Vec<f64> = w
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--window must be LEVEL,WIDTH (got '{w}')"))?;
    match parts[..] {
        [l, wd] if l.is_finite() && wd.is_finite() && wd > 0.0 => {
            Ok(((l - wd / 2.0) as f32, (l + wd / 2.0) as f32))
        }
        _ => bail!("--window must be LEVEL,WIDTH with a positive width (got '{w}')"),
    }
}
