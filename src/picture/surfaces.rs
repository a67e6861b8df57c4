//! Rendered surfaces for people: a small deterministic software rasteriser
//! that draws closed triangle surfaces of heart structures, and contact
//! sheets that lay rendered tiles out in a grid (a cohort, or a strip for an
//! interpolation sequence).
//!
//! # What a tile shows
//!
//! - **Orthographic** projection along one of the patient axes
//!   ([`Viewpoint`]), with the same display conventions as the slice preview
//!   ([`crate::picture::slices`]): seen from the front, the patient's right is on the
//!   image left and superior is up, as a clinician facing the patient sees it.
//!   Orthographic, because sizes must be comparable across tiles and across
//!   the picture (no perspective shrinking of the posterior structures).
//! - The scale comes from a [`Frame`] (a centre and a half extent in world
//!   mm), not from the meshes: one frame for a whole cohort
//!   ([`frame_for`]) makes every tile the same mm per pixel.
//! - Each triangle is coloured by its face label's [`Structure::color`]
//!   (unknown labels grey), shaded with a headlight (light along the view
//!   direction): `0.35 + 0.65 |n . l|`. Two-sided, so an inside-out or
//!   inconsistently oriented mesh still shows. Gouraud shading from
//!   area-weighted vertex normals; a corner whose vertex normal is more than
//!   60 degrees from its face normal (a crease, or a face wound against its
//!   neighbours) uses the face normal instead, so creases stay sharp and a
//!   flipped face cannot darken its neighbourhood.
//! - A z-buffer resolves occlusion; pixels are sampled at their centres, on
//!   a fixed-point grid (1/256 px) with exact integer edge functions and the
//!   top-left fill rule, so triangles sharing an edge neither overlap nor
//!   leave cracks.
//!
//! Everything is single-threaded and a pure function of its inputs: the same
//! meshes, view, frame and size give identical pixels (and PNG bytes).

use crate::base::anatomy::Structure;
use crate::base::geom::{add, cross, dot, normalize, sub};
use crate::mesh::TriMesh;
use crate::picture::{draw_text, text_width, Image, PANEL_BG, PANEL_FRAME};

/// Background of a rendered tile (the preview's panel colour).
pub const TILE_BG: [u8; 3] = PANEL_BG;
/// Writes an image as a PNG, atomically (see [`crate::picture::write_png`]).
pub use crate::picture::write_png;
/// Page background of a contact sheet, title/caption/legend text, and the
/// colour of faces whose label is not one of [`Structure::ALL`]: the preview's.
pub use crate::picture::{PAGE_BG, TEXT, UNKNOWN_LABEL};
/// Frame drawn 1 px outside each tile, so black tiles stand out on the page.
const TILE_FRAME: [u8; 3] = PANEL_FRAME;

/// Ambient term of the shading: surfaces seen edge-on keep this brightness.
pub const AMBIENT: f64 = 0.35;
/// Diffuse (Lambert) term; `AMBIENT + DIFFUSE == 1` at full brightness.
pub const DIFFUSE: f64 = 0.65;
/// Fraction of the bounding box's largest half side added by [`frame_for`].
pub const FRAME_MARGIN: f64 = 0.05;

/// Corners whose vertex normal deviates more than this (cosine; 60 degrees)
/// from the face normal are shaded with the face normal.
const SMOOTH_COS: f64 = 0.5;
/// Sub-pixel steps per pixel of the fixed-point raster grid.
const SUBPIXEL: f64 = 256.0;
/// Triangles with a corner farther than this (pixels) from the image are
/// dropped, which keeps the integer edge functions far from overflow; only a
/// frame much smaller than the meshes gets there.
const MAX_OFFSCREEN_PX: f64 = (1u64 << 20) as f64;

// ---------------------------------------------------------------------------
// Viewpoints and frames
// ---------------------------------------------------------------------------

/// Where the (orthographic) camera stands, relative to the patient.
/// World axes are RAS+: +x patient right, +y anterior, +z superior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Viewpoint {
    /// In front of the patient looking posteriorly: superior up, the
    /// patient's left on the image right (as the coronal preview panel).
    #[default]
    Anterior,
    /// Behind the patient looking anteriorly: superior up, the patient's
    /// right on the image right.
    Posterior,
    /// At the patient's left looking right: superior up, anterior on the
    /// image left (as the sagittal preview panel).
    Left,
    /// At the patient's right looking left: superior up, anterior on the
    /// image right.
    Right,
    /// Above the head looking down: anterior up, the patient's right on the
    /// image right.
    Superior,
    /// Below the feet looking up: anterior up, the patient's left on the
    /// image right (as the axial preview panel).
    Inferior,
}

impl Viewpoint {
    pub const ALL: [Viewpoint; 6] = [
        Viewpoint::Anterior,
        Viewpoint::Posterior,
        Viewpoint::Left,
        Viewpoint::Right,
        Viewpoint::Superior,
        Viewpoint::Inferior,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Viewpoint::Anterior => "anterior",
            Viewpoint::Posterior => "posterior",
            Viewpoint::Left => "left",
            Viewpoint::Right => "right",
            Viewpoint::Superior => "superior",
            Viewpoint::Inferior => "inferior",
        }
    }

    /// Parses [`Viewpoint::name`] (case-insensitive).
    pub fn from_name(s: &str) -> Option<Viewpoint> {
        Viewpoint::ALL
            .into_iter()
            .find(|v| v.name().eq_ignore_ascii_case(s))
    }

    /// What the picture shows, for titles: which way is which on screen.
    pub fn description(self) -> &'static str {
        match self {
            Viewpoint::Anterior => "seen from the front: patient right on image left, superior up",
            Viewpoint::Posterior => "seen from behind: patient right on image right, superior up",
            Viewpoint::Left => "seen from the left: anterior on image left, superior up",
            Viewpoint::Right => "seen from the right: anterior on image right, superior up",
            Viewpoint::Superior => "seen from above: patient right on image right, anterior up",
            Viewpoint::Inferior => "seen from the feet: patient right on image left, anterior up",
        }
    }

    /// World directions of the screen's right and up, and the direction
    /// towards the camera (right x up), all unit RAS+ vectors.
    pub fn basis(self) -> ViewBasis {
        let (right, up) = match self {
            Viewpoint::Anterior => ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            Viewpoint::Posterior => ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            Viewpoint::Left => ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
            Viewpoint::Right => ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            Viewpoint::Superior => ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            Viewpoint::Inferior => ([-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        };
        ViewBasis {
            right,
            up,
            toward_camera: cross(right, up),
        }
    }
}

/// A view's screen axes in world coordinates (see [`Viewpoint::basis`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewBasis {
    pub right: [f64; 3],
    pub up: [f64; 3],
    /// Also the headlight's direction (towards the light).
    pub toward_camera: [f64; 3],
}

/// The world region a tile shows: a cube of side `2 * half_extent_mm`
/// around `center_mm`, whichever axis the view looks along.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub center_mm: [f64; 3],
    pub half_extent_mm: f64,
}

impl Frame {
    /// Millimetres per pixel of a square tile `size_px` wide.
    pub fn mm_per_px(&self, size_px: usize) -> f64 {
        2.0 * self.half_extent_mm / size_px.max(1) as f64
    }
}

/// A frame that holds every vertex of every mesh: the centre of their common
/// bounding box and its largest half side plus [`FRAME_MARGIN`]. Pass all
/// meshes of a cohort to give every tile one scale. Without (finite)
/// vertices, or for a single point, the half extent is 1 mm.
pub fn frame_for(meshes: &[&TriMesh]) -> Frame {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in meshes.iter().flat_map(|m| &m.vertices) {
        if v.iter().all(|c| c.is_finite()) {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
    }
    if lo[0] > hi[0] {
        return Frame {
            center_mm: [0.0; 3],
            half_extent_mm: 1.0,
        };
    }
    let center_mm = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let half = (0..3).map(|a| 0.5 * (hi[a] - lo[a])).fold(0.0, f64::max);
    let half_extent_mm = if half > 0.0 {
        half * (1.0 + FRAME_MARGIN)
    } else {
        1.0
    };
    Frame {
        center_mm,
        half_extent_mm,
    }
}

// ---------------------------------------------------------------------------
// Rasteriser
// ---------------------------------------------------------------------------

/// The colour of a face label: its structure's, or grey.
pub fn label_color(label: u8) -> [u8; 3] {
    Structure::from_label(label).map_or(UNKNOWN_LABEL, Structure::color)
}

/// Brightness for a (unit) normal under the headlight; two-sided.
fn brightness(n: [f64; 3], l: [f64; 3]) -> f64 {
    AMBIENT + DIFFUSE * dot(n, l).abs().min(1.0)
}

fn shade(c: [u8; 3], k: f64) -> [u8; 3] {
    c.map(|v| (v as f64 * k).round().clamp(0.0, 255.0) as u8)
}

/// A projected corner: fixed-point screen position, depth (mm towards the
/// camera; larger is nearer) and brightness.
#[derive(Clone, Copy)]
struct Corner {
    x: i64,
    y: i64,
    depth: f64,
    light: f64,
}

/// Renders `meshes` seen from `view` into a `size_px` square tile covering
/// `frame`, on a [`TILE_BG`] background (see the module docs for the
/// conventions). Triangles with an out-of-range vertex index or a
/// non-finite vertex are skipped; a missing face label draws grey.
pub fn render(meshes: &[&TriMesh], view: Viewpoint, frame: &Frame, size_px: usize) -> Image {
    let mut img = Image::new(size_px, size_px, TILE_BG);
    if size_px == 0 {
        return img;
    }
    let basis = view.basis();
    let l = basis.toward_camera;
    let px_per_mm = 1.0 / frame.mm_per_px(size_px);
    let half = frame.half_extent_mm;
    let mut zbuf = vec![f64::NEG_INFINITY; size_px * size_px];

    for mesh in meshes {
        let normals = vertex_normals(mesh);
        // Screen position (px, y down) and depth of every vertex.
        let projected: Vec<Option<(f64, f64, f64)>> = mesh
            .vertices
            .iter()
            .map(|&v| {
                let d = sub(v, frame.center_mm);
                let sx = (dot(d, basis.right) + half) * px_per_mm;
                let sy = (half - dot(d, basis.up)) * px_per_mm;
                let z = dot(d, l);
                let lim = size_px as f64 + MAX_OFFSCREEN_PX;
                let ok =
                    [sx, sy, z].iter().all(|c| c.is_finite()) && sx.abs() < lim && sy.abs() < lim;
                ok.then_some((sx, sy, z))
            })
            .collect();

        for (t, tri) in mesh.triangles.iter().enumerate() {
            let idx = tri.map(|i| i as usize);
            if idx.iter().any(|&i| i >= mesh.vertices.len()) {
                continue;
            }
            let (Some(p0), Some(p1), Some(p2)) =
                (projected[idx[0]], projected[idx[1]], projected[idx[2]])
            else {
                continue;
            };
            let [a, b, c] = idx.map(|i| mesh.vertices[i]);
            let fnorm = normalize(cross(sub(b, a), sub(c, a)));
            let Some(fnorm) = fnorm else { continue };
            let flat = brightness(fnorm, l);
            let corner = |p: (f64, f64, f64), vi: usize| {
                let light = match normals[vi] {
                    Some(n) if dot(n, fnorm) >= SMOOTH_COS => brightness(n, l),
                    _ => flat,
                };
                Corner {
                    x: (p.0 * SUBPIXEL).round() as i64,
                    y: (p.1 * SUBPIXEL).round() as i64,
                    depth: p.2,
                    light,
                }
            };
            let corners = [corner(p0, idx[0]), corner(p1, idx[1]), corner(p2, idx[2])];
            let color = mesh
                .labels
                .get(t)
                .map_or(UNKNOWN_LABEL, |&lab| label_color(lab));
            raster_triangle(&mut img, &mut zbuf, corners, color);
        }
    }
    img
}

/// Area-weighted vertex normals with the mesh's own orientation (`None`
/// where they cancel or the vertex is unused).
fn vertex_normals(mesh: &TriMesh) -> Vec<Option<[f64; 3]>> {
    let mut acc = vec![[0.0; 3]; mesh.vertices.len()];
    for tri in &mesh.triangles {
        let idx = tri.map(|i| i as usize);
        if idx.iter().any(|&i| i >= mesh.vertices.len()) {
            continue;
        }
        let [a, b, c] = idx.map(|i| mesh.vertices[i]);
        let n = cross(sub(b, a), sub(c, a));
        if n.iter().all(|c| c.is_finite()) {
            for i in idx {
                acc[i] = add(acc[i], n);
            }
        }
    }
    acc.into_iter().map(normalize).collect()
}

/// Twice the signed area of (a, b, p) in fixed point; positive when p is on
/// the inner side of edge a -> b of a triangle with positive area.
fn edge(a: &Corner, b: &Corner, px: i64, py: i64) -> i64 {
    (b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x)
}

/// Top-left rule for a positive-area triangle in y-down screen space: a
/// sample exactly on an edge belongs to the triangle only if the edge is a
/// top edge (horizontal, going right) or a left edge (going up).
fn is_top_left(a: &Corner, b: &Corner) -> bool {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    dy < 0 || (dy == 0 && dx > 0)
}

fn raster_triangle(img: &mut Image, zbuf: &mut [f64], corners: [Corner; 3], color: [u8; 3]) {
    let [v0, mut v1, mut v2] = corners;
    let mut area = edge(&v0, &v1, v2.x, v2.y);
    if area == 0 {
        return;
    }
    if area < 0 {
        std::mem::swap(&mut v1, &mut v2);
        area = -area;
    }
    let size = img.width as i64;
    let s = SUBPIXEL as i64;
    // Pixel i's centre is at (i + 1/2) px; the range of pixels whose centre
    // can lie inside the triangle's bounding box, clipped to the image.
    let first = |lo: i64| ((lo - s / 2) as f64 / s as f64).ceil().max(0.0) as i64;
    let last = |hi: i64| (((hi - s / 2) as f64 / s as f64).floor() as i64).min(size - 1);
    let (x0, x1) = (
        first(v0.x.min(v1.x).min(v2.x)),
        last(v0.x.max(v1.x).max(v2.x)),
    );
    let (y0, y1) = (
        first(v0.y.min(v1.y).min(v2.y)),
        last(v0.y.max(v1.y).max(v2.y)),
    );
    if x0 > x1 || y0 > y1 {
        return;
    }
    // Samples exactly on an edge that is not top-left are excluded by
    // requiring w >= 1 there instead of w >= 0.
    let bias = [
        if is_top_left(&v1, &v2) { 0 } else { 1 },
        if is_top_left(&v2, &v0) { 0 } else { 1 },
        if is_top_left(&v0, &v1) { 0 } else { 1 },
    ];
    let inv_area = 1.0 / area as f64;
    for py in y0..=y1 {
        let sy = py * s + s / 2;
        for px in x0..=x1 {
            let sx = px * s + s / 2;
            let w0 = edge(&v1, &v2, sx, sy);
            let w1 = edge(&v2, &v0, sx, sy);
            let w2 = edge(&v0, &v1, sx, sy);
            if w0 < bias[0] || w1 < bias[1] || w2 < bias[2] {
                continue;
            }
            let (b0, b1, b2) = (
                w0 as f64 * inv_area,
                w1 as f64 * inv_area,
                w2 as f64 * inv_area,
            );
            let depth = b0 * v0.depth + b1 * v1.depth + b2 * v2.depth;
            let o = py as usize * img.width + px as usize;
            if depth > zbuf[o] {
                zbuf[o] = depth;
                let light = b0 * v0.light + b1 * v1.light + b2 * v2.light;
                img.set(px as usize, py as usize, shade(color, light));
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Contact sheets
// ---------------------------------------------------------------------------

/// A rendered picture and the caption drawn under it on a contact sheet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tile {
    pub image: Image,
    pub caption: String,
}

impl Tile {
    pub fn new(image: Image, caption: impl Into<String>) -> Tile {
        Tile {
            image,
            caption: caption.into(),
        }
    }
}

/// Page margin around everything on a contact sheet (pixels).
pub const SHEET_MARGIN: usize = 16;
/// Space between grid cells, horizontally and vertically (pixels).
pub const CELL_GAP: usize = 16;
/// Height of one text line (the preview font's glyph cell at 2x).
pub const LINE_H: usize = 16;
/// Space between a tile and its caption (pixels).
pub const CAPTION_GAP: usize = 6;
/// Space between the title and the grid, and the grid and the legend.
pub const SECTION_GAP: usize = 16;
/// Side of a legend colour swatch (pixels).
pub const SWATCH: usize = 16;
const SWATCH_TEXT_GAP: usize = 6;
const LEGEND_ENTRY_GAP: usize = 20;

/// Where everything goes on a contact sheet (pixels, top-left corners).
/// Every cell has the size of the largest tile (or caption); a smaller tile
/// is centred horizontally in its cell, at its top.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SheetLayout {
    pub width: usize,
    pub height: usize,
    /// Columns actually used: `columns` clamped to 1..=tile count.
    pub columns: usize,
    pub rows: usize,
    pub cell_width: usize,
    /// Tile area plus caption gap and caption line.
    pub cell_height: usize,
    pub title_origin: (usize, usize),
    pub tile_origins: Vec<(usize, usize)>,
    pub caption_origins: Vec<(usize, usize)>,
    pub legend_origin: (usize, usize),
}

fn legend_entry_width(s: Structure) -> usize {
    SWATCH + SWATCH_TEXT_GAP + text_width(s.name()) + LEGEND_ENTRY_GAP
}

/// Width of the legend line (all seven structures).
fn legend_width() -> usize {
    Structure::ALL
        .iter()
        .map(|&s| legend_entry_width(s))
        .sum::<usize>()
        - LEGEND_ENTRY_GAP
}

/// The layout [`contact_sheet`] draws (row-major, `columns` per row).
pub fn sheet_layout(tiles: &[Tile], columns: usize, title: &str) -> SheetLayout {
    let columns = columns.clamp(1, tiles.len().max(1));
    let rows = tiles.len().div_ceil(columns);
    let tile_w = tiles.iter().map(|t| t.image.width).max().unwrap_or(0);
    let tile_h = tiles.iter().map(|t| t.image.height).max().unwrap_or(0);
    let caption_w = tiles
        .iter()
        .map(|t| text_width(&t.caption))
        .max()
        .unwrap_or(0);
    let cell_width = tile_w.max(caption_w);
    let cell_height = tile_h + CAPTION_GAP + LINE_H;
    let grid_w = if tiles.is_empty() {
        0
    } else {
        columns * cell_width + (columns - 1) * CELL_GAP
    };
    let grid_h = if rows == 0 {
        0
    } else {
        rows * cell_height + (rows - 1) * CELL_GAP
    };
    let content_w = grid_w.max(text_width(title)).max(legend_width());

    let title_origin = (SHEET_MARGIN, SHEET_MARGIN);
    let grid_y = SHEET_MARGIN + LINE_H + SECTION_GAP;
    let grid_x = SHEET_MARGIN + (content_w - grid_w) / 2;
    let mut tile_origins = Vec::with_capacity(tiles.len());
    let mut caption_origins = Vec::with_capacity(tiles.len());
    for (i, t) in tiles.iter().enumerate() {
        let cx = grid_x + (i % columns) * (cell_width + CELL_GAP);
        let cy = grid_y + (i / columns) * (cell_height + CELL_GAP);
        tile_origins.push((cx + (cell_width - t.image.width) / 2, cy));
        let cap_w = text_width(&t.caption);
        caption_origins.push((cx + (cell_width - cap_w) / 2, cy + tile_h + CAPTION_GAP));
    }
    let legend_y = grid_y + grid_h + SECTION_GAP;
    SheetLayout {
        width: content_w + 2 * SHEET_MARGIN,
        height: legend_y + SWATCH + SHEET_MARGIN,
        columns,
        rows,
        cell_width,
        cell_height,
        title_origin,
        tile_origins,
        caption_origins,
        legend_origin: (SHEET_MARGIN, legend_y),
    }
}

/// Lays `tiles` out in a grid of `columns` (row-major) on a [`PAGE_BG`]
/// page: `title` on top, each caption centred under its tile, and a legend
/// of the seven structure colours at the bottom. For an interpolation
/// strip pass `columns = tiles.len()`. See [`sheet_layout`] for positions.
pub fn contact_sheet(tiles: &[Tile], columns: usize, title: &str) -> Image {
    let layout = sheet_layout(tiles, columns, title);
    let mut img = Image::new(layout.width, layout.height, PAGE_BG);
    draw_text(
        &mut img,
        title,
        layout.title_origin.0,
        layout.title_origin.1,
        TEXT,
    );
    for ((tile, &(tx, ty)), &(cx, cy)) in tiles
        .iter()
        .zip(&layout.tile_origins)
        .zip(&layout.caption_origins)
    {
        let (w, h) = (tile.image.width, tile.image.height);
        img.frame(tx, ty, w, h, TILE_FRAME);
        for y in 0..h {
            let src = &tile.image.rgb[3 * y * w..3 * (y + 1) * w];
            let o = 3 * ((ty + y) * img.width + tx);
            img.rgb[o..o + 3 * w].copy_from_slice(src);
        }
        draw_text(&mut img, &tile.caption, cx, cy, TEXT);
    }
    let (mut x, y) = layout.legend_origin;
    for s in Structure::ALL {
        img.fill_rect(x, y, SWATCH, SWATCH, s.color());
        draw_text(&mut img, s.name(), x + SWATCH + SWATCH_TEXT_GAP, y, TEXT);
        x += legend_entry_width(s);
    }
    img
}
