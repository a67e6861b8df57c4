//! Pictures for people: a PNG preview of a label map as three orthogonal
//! slices (axial, coronal, sagittal) side by side.
//!
//! # What the picture shows
//!
//! - Each panel is sampled on a square-pixel grid in **world millimetres**
//!   (the map's RAS+ frame: +x patient right, +y anterior, +z superior). For
//!   every panel pixel the world point is mapped through the inverse affine to
//!   a voxel, nearest neighbour. Any axis order, flip or anisotropic spacing of
//!   the file therefore displays the same way, in standard orientation.
//! - All three slices pass through the centroid of the foreground (all
//!   non-zero voxels). The field of view is the world bounding box of the
//!   foreground voxels plus a 10 mm margin; all panels share one mm-per-pixel
//!   scale, chosen so that the largest extent spans about 360 pixels.
//! - **Radiological display conventions** (stated in the picture too):
//!   - axial, seen from the feet: patient right on the image left, anterior up;
//!   - coronal, seen from the front: patient right on the image left, superior up;
//!   - sagittal, seen from the patient's left: anterior on the image left,
//!     superior up.
//!
//!   Orientation letters (R/L, A/P, S/I) sit at the panel edges.
//! - Structures are coloured with [`Structure::color`]; where a structure
//!   meets background or a structure with a lower label, its edge pixels are
//!   drawn in a darker shade ([`outline_color`]), a 1-px outline. Background
//!   inside a panel is black, the page around the panels dark grey.
//! - A title line (the caller's text), a line with the conventions and the
//!   scale, a caption per panel (plane, slice position in mm, viewpoint), a
//!   legend of all seven structures in [`Structure::ALL`] order (names of
//!   structures absent from the map are dimmed) and a scale bar.
//!
//! Text uses the embedded 5x7 bitmap font of [`crate::picture`], drawn at 2x. The
//! output is deterministic: the same map and title give identical PNG bytes.

use std::path::Path;

use nalgebra::{Matrix4, Vector4};
use rayon::prelude::*;

use crate::base::anatomy::Structure;
use crate::base::error::Result;
use crate::labelmap::LabelMap;
/// The picture type of [`render_preview`] (defined in [`crate::picture`]).
pub use crate::picture::Image;
use crate::picture::{
    draw_char, draw_text, text_width, write_png, FONT_SCALE, GLYPH_W, LETTER, LINE_H, PAGE_BG,
    PANEL_BG, PANEL_FRAME, TEXT, TEXT_DIM, UNKNOWN_LABEL,
};

/// Margin (mm) added on every side of the foreground bounding box.
pub const MARGIN_MM: f64 = 10.0;
/// Pixels spanned by the largest field-of-view extent.
pub const PANEL_TARGET_PX: f64 = 360.0;

const PAGE_MARGIN: usize = 16;
const PANEL_GAP: usize = 24;
const SWATCH: usize = 16;

/// The darker shade used for a structure's 1-px outline.
pub fn outline_color(s: Structure) -> [u8; 3] {
    darken(s.color())
}

fn darken(c: [u8; 3]) -> [u8; 3] {
    c.map(|v| ((v as u32 * 11) / 20) as u8)
}

fn label_color(label: u8) -> Option<[u8; 3]> {
    match label {
        0 => None,
        l => Some(Structure::from_label(l).map_or(UNKNOWN_LABEL, Structure::color)),
    }
}

// ---------------------------------------------------------------------------
// Field of view
// ---------------------------------------------------------------------------

/// Where the slices go and what they cover, in world mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Centroid of the foreground voxels: the three slices pass through it.
    /// (Centre of the grid when there is no foreground.)
    pub centroid_mm: [f64; 3],
    /// Field of view: foreground bounding box (voxel boxes) plus [`MARGIN_MM`].
    pub fov_lo_mm: [f64; 3],
    pub fov_hi_mm: [f64; 3],
    /// Edge length of one (square) panel pixel, the same for all panels.
    pub mm_per_px: f64,
    /// Number of non-zero voxels.
    pub foreground_voxels: usize,
}

/// Per-slab foreground statistics; integer sums keep the result independent
/// of how the work is split across threads.
#[derive(Clone, Copy)]
struct Stats {
    count: u64,
    sum: [u64; 3],
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Stats {
    const EMPTY: Stats = Stats {
        count: 0,
        sum: [0; 3],
        lo: [f64::INFINITY; 3],
        hi: [f64::NEG_INFINITY; 3],
    };

    fn include(&mut self, w: [f64; 3]) {
        for (a, &x) in w.iter().enumerate() {
            self.lo[a] = self.lo[a].min(x);
            self.hi[a] = self.hi[a].max(x);
        }
    }

    fn merge(mut self, o: Stats) -> Stats {
        self.count += o.count;
        for a in 0..3 {
            self.sum[a] += o.sum[a];
            self.lo[a] = self.lo[a].min(o.lo[a]);
            self.hi[a] = self.hi[a].max(o.hi[a]);
        }
        self
    }
}

/// Foreground statistics of one k-slice. World extremes of a row of voxels
/// lie at its first and last foreground voxel (the affine is linear).
fn slice_stats(map: &LabelMap, k: usize) -> Stats {
    let [nx, ny, _] = map.dims;
    let mut s = Stats::EMPTY;
    for j in 0..ny {
        let row = &map.data[map.index(0, j, k)..map.index(0, j, k) + nx];
        let (mut first, mut last, mut n) = (None, 0, 0u64);
        for (i, &l) in row.iter().enumerate() {
            if l != 0 {
                n += 1;
                s.sum[0] += i as u64;
                first.get_or_insert(i);
                last = i;
            }
        }
        if let Some(first) = first {
            s.count += n;
            s.sum[1] += n * j as u64;
            s.sum[2] += n * k as u64;
            s.include(map.world([first as f64, j as f64, k as f64]));
            s.include(map.world([last as f64, j as f64, k as f64]));
        }
    }
    s
}

/// [`plan_view`] whose field of view is the whole grid (an underlay shows
/// the body around the heart); the slices still pass through the centroid.
pub fn plan_grid_view(map: &LabelMap) -> View {
    let mut view = plan_view(map);
    let (_, mut lo, mut hi) = grid_extent(map);
    for a in 0..3 {
        let half: f64 = (0..3).map(|c| map.affine[(a, c)].abs()).sum::<f64>() * 0.5;
        lo[a] -= half;
        hi[a] += half;
    }
    let largest = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    view.fov_lo_mm = lo;
    view.fov_hi_mm = hi;
    view.mm_per_px = largest / PANEL_TARGET_PX;
    view
}

/// Centroid, field of view and scale for a map.
pub fn plan_view(map: &LabelMap) -> View {
    let [nx, ny, nz] = map.dims;
    let valid = nx * ny * nz > 0 && map.data.len() == nx * ny * nz;
    let stats = if valid {
        (0..nz)
            .into_par_iter()
            .map(|k| slice_stats(map, k))
            .reduce(|| Stats::EMPTY, Stats::merge)
    } else {
        Stats::EMPTY
    };
    let (centroid_mm, mut lo, mut hi) = if stats.count > 0 {
        let n = stats.count as f64;
        let c = map.world(stats.sum.map(|s| s as f64 / n));
        (c, stats.lo, stats.hi)
    } else {
        grid_extent(map)
    };
    // Grow the voxel-centre box by half a voxel (its world extent) and the margin.
    for a in 0..3 {
        let half: f64 = (0..3).map(|c| map.affine[(a, c)].abs()).sum::<f64>() * 0.5;
        lo[a] -= half + MARGIN_MM;
        hi[a] += half + MARGIN_MM;
    }
    let largest = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    View {
        centroid_mm,
        fov_lo_mm: lo,
        fov_hi_mm: hi,
        mm_per_px: largest / PANEL_TARGET_PX,
        foreground_voxels: stats.count as usize,
    }
}

/// Centre and world box of the whole grid (used when there is no foreground).
fn grid_extent(map: &LabelMap) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let top = map.dims.map(|n| n.saturating_sub(1) as f64);
    let centre = map.world(top.map(|t| t / 2.0));
    let mut s = Stats::EMPTY;
    for corner in 0..8 {
        let ijk = [0, 1, 2].map(|a| if corner >> a & 1 == 1 { top[a] } else { 0.0 });
        s.include(map.world(ijk));
    }
    (centre, s.lo, s.hi)
}

// ---------------------------------------------------------------------------
// Panels
// ---------------------------------------------------------------------------

/// The three slice planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plane {
    Axial,
    Coronal,
    Sagittal,
}

impl Plane {
    pub const ALL: [Plane; 3] = [Plane::Axial, Plane::Coronal, Plane::Sagittal];

    pub fn name(self) -> &'static str {
        match self {
            Plane::Axial => "axial",
            Plane::Coronal => "coronal",
            Plane::Sagittal => "sagittal",
        }
    }

    /// World axes (0 x, 1 y, 2 z) along the image's columns and rows, and the
    /// axis held fixed. Both image axes run from the positive world direction
    /// (image left / top) to the negative one (image right / bottom).
    pub fn axes(self) -> (usize, usize, usize) {
        match self {
            Plane::Axial => (0, 1, 2),
            Plane::Coronal => (0, 2, 1),
            Plane::Sagittal => (1, 2, 0),
        }
    }

    /// Orientation letters at the left, right, top and bottom edges.
    pub fn edge_letters(self) -> [char; 4] {
        let (h, v, _) = self.axes();
        [POS_LETTER[h], NEG_LETTER[h], POS_LETTER[v], NEG_LETTER[v]]
    }

    /// Where the viewer stands.
    pub fn viewpoint(self) -> &'static str {
        match self {
            Plane::Axial => "seen from feet",
            Plane::Coronal => "seen from front",
            Plane::Sagittal => "seen from left",
        }
    }
}

const POS_LETTER: [char; 3] = ['R', 'A', 'S'];
const NEG_LETTER: [char; 3] = ['L', 'P', 'I'];
const AXIS_NAME: [char; 3] = ['x', 'y', 'z'];

/// One sampled slice: internal labels, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub plane: Plane,
    pub width: usize,
    pub height: usize,
    /// World coordinate (mm) of the slice along the plane's fixed axis.
    pub slice_mm: f64,
    pub labels: Vec<u8>,
    /// Grey levels of an underlay image (0..255), when drawn with one.
    pub grey: Option<Vec<u8>>,
}

/// An image drawn under the labels: its values on the label map's grid
/// (x fastest) and the window mapped to black..white.
#[derive(Clone, Debug, PartialEq)]
pub struct Underlay {
    pub values: Vec<f32>,
    pub lo: f32,
    pub hi: f32,
}

/// The grey window of an image: a cardiac CT window (level 150, width 900:
/// fat dark grey, myocardium mid grey, contrast bright) when the values look
/// like HU (air near -1000), else its 1st to 99th percentile.
pub fn default_window(values: &[f32]) -> (f32, f32) {
    let mut sorted: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        return (0.0, 1.0);
    }
    sorted.sort_by(f32::total_cmp);
    let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
    if q(0.0) <= -900.0 {
        (-300.0, 600.0)
    } else {
        let (lo, hi) = (q(0.01), q(0.99));
        (lo, if hi > lo { hi } else { lo + 1.0 })
    }
}

impl Panel {
    pub fn label(&self, u: usize, v: usize) -> u8 {
        self.labels[v * self.width + u]
    }
}

/// Samples the three panels (nearest neighbour in world mm) for a view.
pub fn sample_panels(map: &LabelMap, view: &View, underlay: Option<&Underlay>) -> [Panel; 3] {
    let inv = map.affine.try_inverse().unwrap_or_else(Matrix4::identity);
    Plane::ALL.map(|p| sample_panel(map, underlay, &inv, view, p))
}

fn panel_px(view: &View, axis: usize) -> usize {
    let ext = view.fov_hi_mm[axis] - view.fov_lo_mm[axis];
    ((ext / view.mm_per_px).round() as usize).max(1)
}

fn sample_panel(
    map: &LabelMap,
    underlay: Option<&Underlay>,
    inv: &Matrix4<f64>,
    view: &View,
    plane: Plane,
) -> Panel {
    let (ah, av, af) = plane.axes();
    let (w, h) = (panel_px(view, ah), panel_px(view, av));
    let centre = |a: usize| 0.5 * (view.fov_lo_mm[a] + view.fov_hi_mm[a]);
    let (ch, cv) = (centre(ah), centre(av));
    let mpp = view.mm_per_px;
    let mut voxels = vec![None; w * h];
    for (v, row) in voxels.chunks_mut(w).enumerate() {
        for (u, out) in row.iter_mut().enumerate() {
            let mut p = [0.0; 3];
            p[af] = view.centroid_mm[af];
            p[ah] = ch + (w as f64 / 2.0 - u as f64 - 0.5) * mpp;
            p[av] = cv + (h as f64 / 2.0 - v as f64 - 0.5) * mpp;
            *out = lookup(map, inv, p);
        }
    }
    let labels = voxels
        .iter()
        .map(|x| x.map_or(0, |i| map.data[i]))
        .collect();
    let grey = underlay.map(|u| {
        let span = (u.hi - u.lo).max(1e-6);
        voxels
            .iter()
            .map(|x| {
                x.map_or(0, |i| {
                    (255.0 * ((u.values[i] - u.lo) / span).clamp(0.0, 1.0)).round() as u8
                })
            })
            .collect()
    });
    Panel {
        plane,
        width: w,
        height: h,
        slice_mm: view.centroid_mm[af],
        labels,
        grey,
    }
}

/// Index of the voxel nearest to world point `p`; `None` outside the grid.
fn lookup(map: &LabelMap, inv: &Matrix4<f64>, p: [f64; 3]) -> Option<usize> {
    let q = inv * Vector4::new(p[0], p[1], p[2], 1.0);
    let mut ijk = [0usize; 3];
    for a in 0..3 {
        let r = q[a].round();
        if !(r >= 0.0 && r < map.dims[a] as f64) {
            return None;
        }
        ijk[a] = r as usize;
    }
    Some(map.index(ijk[0], ijk[1], ijk[2])).filter(|&i| i < map.data.len())
}

/// Draws a panel at (x0, y0): structure colours, 1-px outlines, frame, letters.
fn draw_panel(img: &mut Image, panel: &Panel, x0: usize, y0: usize) {
    let (w, h) = (panel.width, panel.height);
    for v in 0..h {
        for u in 0..w {
            let l = panel.label(u, v);
            let edge = l != 0 && is_edge(panel, u, v, l);
            let c = match (&panel.grey, label_color(l)) {
                // With an underlay: the image in grey, the structures as
                // outlines in their own colour.
                (Some(_), Some(c)) if edge => c,
                (Some(g), _) => [g[v * w + u]; 3],
                (None, None) => PANEL_BG,
                (None, Some(c)) if edge => darken(c),
                (None, Some(c)) => c,
            };
            img.set(x0 + u, y0 + v, c);
        }
    }
    img.frame(x0, y0, w, h, PANEL_FRAME);
    draw_edge_letters(img, panel, x0, y0);
}

/// A pixel is on an outline if a 4-neighbour (outside the panel counts as
/// background) has a lower label: one pixel wide on every boundary.
fn is_edge(panel: &Panel, u: usize, v: usize, l: u8) -> bool {
    let n = |du: isize, dv: isize| -> u8 {
        let (uu, vv) = (u as isize + du, v as isize + dv);
        if uu < 0 || vv < 0 || uu >= panel.width as isize || vv >= panel.height as isize {
            0
        } else {
            panel.label(uu as usize, vv as usize)
        }
    };
    [n(-1, 0), n(1, 0), n(0, -1), n(0, 1)]
        .iter()
        .any(|&m| m < l)
}

fn draw_edge_letters(img: &mut Image, panel: &Panel, x0: usize, y0: usize) {
    let [left, right, top, bottom] = panel.plane.edge_letters();
    let (w, h) = (panel.width, panel.height);
    let gw = GLYPH_W * FONT_SCALE;
    let gh = 7 * FONT_SCALE;
    let pad = 4;
    let midx = x0 + w / 2 - gw / 2;
    let midy = y0 + h / 2 - gh / 2;
    draw_char(img, left, x0 + pad, midy, LETTER);
    draw_char(img, right, (x0 + w).saturating_sub(pad + gw), midy, LETTER);
    draw_char(img, top, midx, y0 + pad, LETTER);
    draw_char(img, bottom, midx, (y0 + h).saturating_sub(pad + gh), LETTER);
}

// ---------------------------------------------------------------------------
// Legend and scale bar
// ---------------------------------------------------------------------------

const LEGEND_ENTRY_GAP: usize = 20;
const SWATCH_TEXT_GAP: usize = 6;
const SCALE_TEXT_GAP: usize = 12;

fn legend_entry_width(s: Structure) -> usize {
    SWATCH + SWATCH_TEXT_GAP + text_width(s.name()) + LEGEND_ENTRY_GAP
}

/// The scale bar's length (mm): the longest of 1, 2, 5, 10, 20, 50, 100 ...
/// that fits in 200 px.
fn scale_bar_mm(mm_per_px: f64) -> f64 {
    let mut best = 1.0;
    for decade in [1.0, 10.0, 100.0, 1000.0] {
        for m in [1.0, 2.0, 5.0] {
            if m * decade / mm_per_px <= 200.0 {
                best = m * decade;
            }
        }
    }
    best
}

fn scale_bar_text(mm: f64) -> String {
    format!("{mm} mm")
}

fn scale_bar_width(mm_per_px: f64) -> usize {
    let mm = scale_bar_mm(mm_per_px);
    (mm / mm_per_px).round() as usize + SCALE_TEXT_GAP + text_width(&scale_bar_text(mm))
}

fn legend_width(mm_per_px: f64) -> usize {
    Structure::ALL
        .iter()
        .map(|&s| legend_entry_width(s))
        .sum::<usize>()
        + LEGEND_ENTRY_GAP
        + scale_bar_width(mm_per_px)
}

/// One swatch and name per structure (absent ones dimmed), then the scale bar.
fn draw_legend(img: &mut Image, map: &LabelMap, mm_per_px: f64, x0: usize, y0: usize) {
    let counts = map.label_counts();
    let mut x = x0;
    for s in Structure::ALL {
        img.fill_rect(x, y0, SWATCH, SWATCH, s.color());
        img.frame(x + 1, y0 + 1, SWATCH - 2, SWATCH - 2, outline_color(s));
        let present = counts[s.label() as usize] > 0;
        let color = if present { TEXT } else { TEXT_DIM };
        draw_text(img, s.name(), x + SWATCH + SWATCH_TEXT_GAP, y0, color);
        x += legend_entry_width(s);
    }
    draw_scale_bar(img, mm_per_px, x + LEGEND_ENTRY_GAP, y0);
}

fn draw_scale_bar(img: &mut Image, mm_per_px: f64, x0: usize, y0: usize) {
    let mm = scale_bar_mm(mm_per_px);
    let len = (mm / mm_per_px).round() as usize;
    let mid = y0 + SWATCH / 2;
    img.fill_rect(x0, mid - 1, len, 3, TEXT);
    img.fill_rect(x0, y0 + 2, 2, SWATCH - 4, TEXT);
    img.fill_rect((x0 + len).saturating_sub(2), y0 + 2, 2, SWATCH - 4, TEXT);
    draw_text(
        img,
        &scale_bar_text(mm),
        x0 + len + SCALE_TEXT_GAP,
        y0,
        TEXT,
    );
}

// ---------------------------------------------------------------------------
// Layout
// ---------------------------------------------------------------------------

fn caption(panel: &Panel) -> String {
    let (_, _, af) = panel.plane.axes();
    format!(
        "{} {}={:.1} mm",
        panel.plane.name(),
        AXIS_NAME[af],
        panel.slice_mm
    )
}

fn conventions_line(view: &View) -> String {
    format!(
        "radiological view, RAS+ world mm, {:.3} mm/px, slices through foreground centroid",
        view.mm_per_px
    )
}

/// Width of the cell that holds a panel and its two caption lines.
fn cell_width(panel: &Panel) -> usize {
    panel
        .width
        .max(text_width(&caption(panel)))
        .max(text_width(panel.plane.viewpoint()))
}

/// Renders the preview picture (see the module docs for what it shows).
/// Never fails: a map without foreground shows its whole grid.
pub fn render_preview(map: &LabelMap, title: &str) -> Image {
    render(map, None, title)
}

/// [`render_preview`] with `underlay` in grey under the structures' outlines.
pub fn render_preview_with_underlay(map: &LabelMap, underlay: &Underlay, title: &str) -> Image {
    render(map, Some(underlay), title)
}

fn render(map: &LabelMap, underlay: Option<&Underlay>, title: &str) -> Image {
    let view = match underlay {
        Some(_) => plan_grid_view(map),
        None => plan_view(map),
    };
    let panels = sample_panels(map, &view, underlay);
    let conventions = conventions_line(&view);

    let cells: Vec<usize> = panels.iter().map(cell_width).collect();
    let row_w = cells.iter().sum::<usize>() + PANEL_GAP * (cells.len() - 1);
    let row_h = panels.iter().map(|p| p.height).max().unwrap_or(1);
    let content_w = row_w
        .max(text_width(title))
        .max(text_width(&conventions))
        .max(legend_width(view.mm_per_px));

    let title_y = PAGE_MARGIN;
    let conv_y = title_y + LINE_H + 8;
    let row_y = conv_y + LINE_H + 16;
    let caption_y = row_y + row_h + 10;
    let legend_y = caption_y + 2 * (LINE_H + 4) + 14;
    let width = content_w + 2 * PAGE_MARGIN;
    let height = legend_y + SWATCH + PAGE_MARGIN;

    let mut img = Image::new(width, height, PAGE_BG);
    draw_text(&mut img, title, PAGE_MARGIN, title_y, TEXT);
    draw_text(&mut img, &conventions, PAGE_MARGIN, conv_y, TEXT_DIM);
    let mut x = PAGE_MARGIN + (content_w - row_w) / 2;
    for (panel, &cell) in panels.iter().zip(&cells) {
        let px = x + (cell - panel.width) / 2;
        draw_panel(&mut img, panel, px, row_y + (row_h - panel.height) / 2);
        draw_text(&mut img, &caption(panel), px, caption_y, TEXT);
        draw_text(
            &mut img,
            panel.plane.viewpoint(),
            px,
            caption_y + LINE_H + 4,
            TEXT_DIM,
        );
        x += cell + PANEL_GAP;
    }
    draw_legend(&mut img, map, view.mm_per_px, PAGE_MARGIN, legend_y);
    img
}

// ---------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------

/// Renders the preview and writes it as a PNG to `path`, atomically (a
/// temporary file in the same directory, then a rename). Errors name `path`.
pub fn write_preview(path: &Path, map: &LabelMap, title: &str) -> Result<()> {
    write_png(path, &render_preview(map, title))
}

/// [`write_preview`] with an underlay image.
pub fn write_preview_with_underlay(
    path: &Path,
    map: &LabelMap,
    underlay: &Underlay,
    title: &str,
) -> Result<()> {
    write_png(path, &render_preview_with_underlay(map, underlay, title))
}
