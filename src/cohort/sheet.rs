//! Pictures of generated subjects: every subject's surfaces rendered from
//! the front at one shared scale (the model's cube, so sizes compare across
//! subjects, sweeps and interpolation steps), captioned, in a grid: the
//! sweep's `contact-sheet.png` (manifest order) and an interpolation's
//! `strip.png` (one row).

use std::path::{Path, PathBuf};

use super::Manifest;
use crate::base::anatomy::{CubeMapping, LabelConvention};
use crate::base::error::Result;
use crate::mesh::io;
use crate::picture::slices::Image;
use crate::picture::surfaces::{self, Frame, Tile, Viewpoint};

/// Pixels per tile side.
pub const TILE_PX: usize = 160;

/// The tile of the subject folder `dir` (its `surfaces.vtp`); a blank tile
/// marked "(no mesh)" when it has none (a failed subject).
fn tile(dir: &Path, frame: &Frame, caption: &str) -> Tile {
    match io::read_surface(&dir.join("surfaces.vtp"), LabelConvention::ImageChd) {
        Ok(mesh) => Tile::new(
            surfaces::render(&[&mesh], Viewpoint::Anterior, frame, TILE_PX),
            caption,
        ),
        Err(_) => Tile::new(
            Image::new(TILE_PX, TILE_PX, surfaces::TILE_BG),
            format!("{caption} (no mesh)"),
        ),
    }
}

/// Renders `<out>/<subject>/` for every `(subject, caption)` into a sheet of
/// `columns` columns, written as `<out>/<file>`; returns its path.
pub fn write_sheet(
    out: &Path,
    entries: &[(String, String)],
    mapping: &CubeMapping,
    columns: usize,
    title: &str,
    file: &str,
) -> Result<PathBuf> {
    let frame = Frame {
        center_mm: mapping.center_mm,
        half_extent_mm: mapping.half_extent_mm,
    };
    let tiles: Vec<Tile> = entries
        .iter()
        .map(|(s, c)| tile(&out.join(s), &frame, c))
        .collect();
    let path = out.join(file);
    surfaces::write_png(
        &path,
        &surfaces::contact_sheet(&tiles, columns.max(1), title),
    )?;
    Ok(path)
}

/// The sweep's `contact-sheet.png`: captions "type #index" (and FAIL).
pub fn write_contact_sheet(
    out: &Path,
    mapping: &CubeMapping,
    m: &Manifest,
    columns: usize,
) -> Result<PathBuf> {
    let entries: Vec<(String, String)> = m
        .rows
        .iter()
        .map(|r| {
            (
                r.subject.clone(),
                format!(
                    "{} #{}{}",
                    r.type_,
                    r.index,
                    if r.passed { "" } else { " FAIL" }
                ),
            )
        })
        .collect();
    let fp = &m.model_fingerprint;
    let title = format!(
        "{} subjects, anterior view, model {}",
        m.rows.len(),
        &fp[..12.min(fp.len())]
    );
    write_sheet(out, &entries, mapping, columns, &title, "contact-sheet.png")
}
