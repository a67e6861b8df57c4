//! The surface renderer and contact sheets: coverage matches the projected
//! area, shading follows Lambert, occlusion and orientation follow the
//! conventions, output is deterministic, and sheets are laid out as stated.

use crate::util;

use std::f64::consts::PI;

use chdmesh::base::anatomy::Structure;
use chdmesh::mesh::TriMesh;
use chdmesh::picture::surfaces::{
    contact_sheet, frame_for, render, sheet_layout, write_png, Frame, Tile, Viewpoint, AMBIENT,
    CELL_GAP, DIFFUSE, PAGE_BG, SHEET_MARGIN, TEXT, TILE_BG,
};
use chdmesh::picture::{encode_png, text_width, Image};

// ---------------------------------------------------------------------------
// Test meshes and helpers
// ---------------------------------------------------------------------------

/// An outward-wound icosphere of radius `r` around `c`, all faces `s`.
fn icosphere(subdivisions: u32, c: [f64; 3], r: f64, s: Structure) -> TriMesh {
    let (v, f) = util::icosphere(subdivisions);
    let vertices = v
        .into_iter()
        .map(|p| [c[0] + r * p[0], c[1] + r * p[1], c[2] + r * p[2]])
        .collect();
    let labels = vec![s.label(); f.len()];
    TriMesh {
        vertices,
        triangles: f,
        labels,
    }
}

/// The same surface wound the other way (inside out).
fn inside_out(m: &TriMesh) -> TriMesh {
    let mut out = m.clone();
    for t in &mut out.triangles {
        t.swap(1, 2);
    }
    out
}

fn foreground(img: &Image) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for y in 0..img.height {
        for x in 0..img.width {
            if img.pixel(x, y) != TILE_BG {
                out.push((x, y));
            }
        }
    }
    out
}

fn centroid(px: &[(usize, usize)]) -> (f64, f64) {
    let n = px.len() as f64;
    let sx: f64 = px.iter().map(|p| p.0 as f64 + 0.5).sum();
    let sy: f64 = px.iter().map(|p| p.1 as f64 + 0.5).sum();
    (sx / n, sy / n)
}

/// The structure whose colour, scaled, best explains `c`, and the scale.
fn classify(c: [u8; 3]) -> (Structure, f64) {
    let mut best = (Structure::LV, 0.0, f64::INFINITY);
    for s in Structure::ALL {
        let k = s.color().map(|v| v as f64);
        let p = c.map(|v| v as f64);
        let kk: f64 = k.iter().map(|v| v * v).sum();
        let scale = (0..3).map(|i| p[i] * k[i]).sum::<f64>() / kk;
        let resid: f64 = (0..3).map(|i| (p[i] - scale * k[i]).powi(2)).sum();
        if resid < best.2 {
            best = (s, scale, resid);
        }
    }
    (best.0, best.1)
}

/// Pixel (column, row) of world point `p` in the anterior view, written out
/// from the convention (patient right on the image left, superior up)
/// rather than from the renderer's own basis.
fn anterior_pixel(frame: &Frame, size: usize, p: [f64; 3]) -> (usize, usize) {
    let mmpp = frame.mm_per_px(size);
    let col = (frame.center_mm[0] - p[0] + frame.half_extent_mm) / mmpp;
    let row = (frame.center_mm[2] - p[2] + frame.half_extent_mm) / mmpp;
    (col.floor() as usize, row.floor() as usize)
}

// ---------------------------------------------------------------------------
// Coverage and shading
// ---------------------------------------------------------------------------

#[test]
fn sphere_covers_pi_r_squared_from_every_side() {
    let c = [5.0, -3.0, 7.0];
    let r = 20.0;
    let sphere = icosphere(4, c, r, Structure::LV);
    let frame = Frame {
        center_mm: c,
        half_extent_mm: 25.0,
    };
    let size = 256;
    let mmpp = frame.mm_per_px(size);
    let expected = PI * r * r / (mmpp * mmpp);
    for view in Viewpoint::ALL {
        let img = render(&[&sphere], view, &frame, size);
        assert_eq!((img.width, img.height), (size, size));
        let fg = foreground(&img);
        let n = fg.len() as f64;
        assert!(
            (n - expected).abs() / expected < 0.03,
            "{view:?}: {n} foreground pixels, expected {expected:.0}"
        );
        // Centred on the frame centre, whichever the view.
        let (cx, cy) = centroid(&fg);
        assert!(
            (cx - 128.0).abs() < 0.5 && (cy - 128.0).abs() < 0.5,
            "{view:?}: centroid {cx},{cy}"
        );
        // Every pixel is the structure colour, somewhere between ambient and full.
        for &(x, y) in &fg {
            let (s, k) = classify(img.pixel(x, y));
            assert_eq!(s, Structure::LV);
            assert!(k > AMBIENT - 0.02 && k < 1.0 + 0.02, "brightness {k}");
        }
    }
}

#[test]
fn shading_is_lambert_under_a_headlight() {
    let c = [0.0, 0.0, 0.0];
    let r = 20.0;
    let sphere = icosphere(4, c, r, Structure::Myo);
    let frame = Frame {
        center_mm: c,
        half_extent_mm: 25.0,
    };
    let size = 256;
    let img = render(&[&sphere], Viewpoint::Anterior, &frame, size);
    let full = Structure::Myo.color();
    let centre = img.pixel(128, 128);
    for i in 0..3 {
        assert!(
            (centre[i] as i32 - full[i] as i32).abs() <= 2,
            "centre {centre:?} vs full colour {full:?}"
        );
    }
    // Along a radius the brightness follows 0.35 + 0.65 cos(angle of incidence).
    let mmpp = frame.mm_per_px(size);
    for frac in [0.2, 0.4, 0.6, 0.8] {
        let x = (128.0 + frac * r / mmpp).floor() as usize;
        // The sample is the pixel centre, half a pixel below the centre row.
        let d_px = (x as f64 + 0.5 - 128.0).hypot(0.5);
        let rho = (d_px * mmpp / r).min(1.0);
        let want = AMBIENT + DIFFUSE * (1.0 - rho * rho).sqrt();
        let (s, k) = classify(img.pixel(x, 128));
        assert_eq!(s, Structure::Myo);
        assert!(
            (k - want).abs() < 0.03,
            "at {frac} r: brightness {k}, expected {want}"
        );
    }
    // Near the silhouette: clearly darker than the centre.
    let edge_x = (128.0 + 0.97 * r / mmpp).floor() as usize;
    let edge = img.pixel(edge_x, 128);
    assert_ne!(edge, TILE_BG);
    let (_, k_edge) = classify(edge);
    assert!(k_edge < 0.65, "silhouette brightness {k_edge}");
    for i in 0..3 {
        assert!(
            edge[i] < centre[i],
            "silhouette {edge:?} not darker than centre {centre:?}"
        );
    }
}

#[test]
fn inside_out_meshes_render_the_same() {
    let sphere = icosphere(3, [1.0, 2.0, 3.0], 15.0, Structure::RA);
    let flipped = inside_out(&sphere);
    let frame = frame_for(&[&sphere]);
    let a = render(&[&sphere], Viewpoint::Left, &frame, 128);
    let b = render(&[&flipped], Viewpoint::Left, &frame, 128);
    assert_eq!(foreground(&a), foreground(&b), "coverage differs");
    for (p, q) in a.rgb.iter().zip(&b.rgb) {
        assert!((*p as i32 - *q as i32).abs() <= 1);
    }
}

#[test]
fn shared_edges_are_filled_exactly_once() {
    // A 20 x 20 px square facing the camera, split along a diagonal that
    // passes exactly through pixel centres: the top-left rule must give each
    // of those samples to exactly one of the two triangles.
    let frame = Frame {
        center_mm: [0.0; 3],
        half_extent_mm: 32.0,
    };
    let size = 64; // 1 mm per px
    let vertices = vec![
        [10.0, 0.0, 10.0],
        [-10.0, 0.0, 10.0],
        [-10.0, 0.0, -10.0],
        [10.0, 0.0, -10.0],
    ];
    let tri = |t: [u32; 3], s: Structure| TriMesh {
        vertices: vertices.clone(),
        triangles: vec![t],
        labels: vec![s.label()],
    };
    let a = tri([0, 1, 2], Structure::LV);
    let b = tri([0, 2, 3], Structure::RV);
    let na = foreground(&render(&[&a], Viewpoint::Anterior, &frame, size)).len();
    let nb = foreground(&render(&[&b], Viewpoint::Anterior, &frame, size)).len();
    let mut counts = [na, nb];
    counts.sort();
    assert_eq!(
        counts,
        [190, 210],
        "diagonal samples double-counted or dropped"
    );
    let both = render(&[&a, &b], Viewpoint::Anterior, &frame, size);
    let fg = foreground(&both);
    assert_eq!(fg.len(), 400);
    assert!(fg
        .iter()
        .all(|&(x, y)| (22..42).contains(&x) && (22..42).contains(&y)));
    // Full brightness: the square faces the camera.
    let full = [Structure::LV.color(), Structure::RV.color()];
    assert!(fg.iter().all(|&(x, y)| full.contains(&both.pixel(x, y))));
}

// ---------------------------------------------------------------------------
// Occlusion and orientation
// ---------------------------------------------------------------------------

#[test]
fn the_nearer_surface_hides_the_farther_one() {
    // LV anterior (+y) and a little to the patient's right, RV posterior.
    let front = icosphere(4, [5.0, 10.0, 0.0], 15.0, Structure::LV);
    let back = icosphere(4, [-5.0, -10.0, 0.0], 15.0, Structure::RV);
    let frame = Frame {
        center_mm: [0.0; 3],
        half_extent_mm: 30.0,
    };
    let size = 240;
    let ant = render(&[&front, &back], Viewpoint::Anterior, &frame, size);
    assert_eq!(
        ant,
        render(&[&back, &front], Viewpoint::Anterior, &frame, size),
        "draw order matters"
    );
    let post = render(&[&front, &back], Viewpoint::Posterior, &frame, size);

    // Where both project (x = 0): the front one from the front, the back one from behind.
    let (col, row) = anterior_pixel(&frame, size, [0.0, 0.0, 0.0]);
    assert_eq!(classify(ant.pixel(col, row)).0, Structure::LV);
    let post_col = size - 1 - col; // posterior view mirrors left-right
    assert_eq!(classify(post.pixel(post_col, row)).0, Structure::RV);
    // Where only one projects, it shows from both sides.
    let (col, row) = anterior_pixel(&frame, size, [-15.0, 0.0, 0.0]);
    assert_eq!(classify(ant.pixel(col, row)).0, Structure::RV);
    let (col, row) = anterior_pixel(&frame, size, [15.0, 0.0, 0.0]);
    assert_eq!(classify(ant.pixel(col, row)).0, Structure::LV);
    assert_eq!(classify(post.pixel(size - 1 - col, row)).0, Structure::LV);

    // Every pixel where both overlap shows the front one.
    let only_back = render(&[&back], Viewpoint::Anterior, &frame, size);
    let only_front = render(&[&front], Viewpoint::Anterior, &frame, size);
    let mut overlap = 0;
    for y in 0..size {
        for x in 0..size {
            if only_back.pixel(x, y) != TILE_BG && only_front.pixel(x, y) != TILE_BG {
                overlap += 1;
                assert_eq!(ant.pixel(x, y), only_front.pixel(x, y), "at {x},{y}");
            }
        }
    }
    assert!(
        overlap > 5000,
        "the spheres should overlap in projection ({overlap})"
    );
}

#[test]
fn orientation_follows_the_display_conventions() {
    let frame = Frame {
        center_mm: [0.0; 3],
        half_extent_mm: 40.0,
    };
    let size = 160;
    let at = |p: [f64; 3], view: Viewpoint| {
        let m = icosphere(2, p, 10.0, Structure::Ao);
        let (x, y) = centroid(&foreground(&render(&[&m], view, &frame, size)));
        // Pixel offsets from the centre, x right, y up.
        (x - 80.0, 80.0 - y)
    };
    use Viewpoint::*;
    // (view, world offset, expected screen direction)
    let cases: [(Viewpoint, [f64; 3], (f64, f64)); 12] = [
        // Anterior: patient right (+x) on the image left, superior up.
        (Anterior, [20.0, 0.0, 0.0], (-1.0, 0.0)),
        (Anterior, [0.0, 0.0, 20.0], (0.0, 1.0)),
        (Posterior, [20.0, 0.0, 0.0], (1.0, 0.0)),
        (Posterior, [0.0, 0.0, 20.0], (0.0, 1.0)),
        // Left lateral: anterior on the image left.
        (Left, [0.0, 20.0, 0.0], (-1.0, 0.0)),
        (Left, [0.0, 0.0, 20.0], (0.0, 1.0)),
        (Right, [0.0, 20.0, 0.0], (1.0, 0.0)),
        (Right, [0.0, 0.0, 20.0], (0.0, 1.0)),
        // From the feet: patient right on the image left, anterior up.
        (Inferior, [20.0, 0.0, 0.0], (-1.0, 0.0)),
        (Inferior, [0.0, 20.0, 0.0], (0.0, 1.0)),
        (Superior, [20.0, 0.0, 0.0], (1.0, 0.0)),
        (Superior, [0.0, 20.0, 0.0], (0.0, 1.0)),
    ];
    let px = 20.0 / frame.mm_per_px(size);
    for (view, p, (ex, ey)) in cases {
        let (x, y) = at(p, view);
        assert!(
            (x - ex * px).abs() < 1.0 && (y - ey * px).abs() < 1.0,
            "{view:?}: sphere at {p:?} drawn at ({x:.1}, {y:.1}) px from centre"
        );
    }
    // The brief's check in words: patient right is the image's left half.
    let m = icosphere(3, [20.0, 0.0, 0.0], 10.0, Structure::RA);
    let fg = foreground(&render(&[&m], Viewpoint::default(), &frame, size));
    assert!(!fg.is_empty() && fg.iter().all(|&(x, _)| x < size / 2));
}

// ---------------------------------------------------------------------------
// Frames, determinism, files, speed
// ---------------------------------------------------------------------------

#[test]
fn frame_holds_all_meshes_with_a_margin() {
    let boxy = |lo: [f64; 3], hi: [f64; 3]| TriMesh {
        vertices: vec![lo, hi],
        triangles: vec![],
        labels: vec![],
    };
    let a = boxy([0.0, 0.0, 0.0], [10.0, 4.0, 2.0]);
    let b = boxy([-2.0, 1.0, 0.0], [1.0, 3.0, 30.0]);
    let f = frame_for(&[&a]);
    assert_eq!(f.center_mm, [5.0, 2.0, 1.0]);
    assert!((f.half_extent_mm - 5.25).abs() < 1e-12);
    let f = frame_for(&[&a, &b]);
    assert_eq!(f.center_mm, [4.0, 2.0, 15.0]);
    assert!((f.half_extent_mm - 15.75).abs() < 1e-12);
    assert!((f.mm_per_px(100) - 0.315).abs() < 1e-12);
    let empty = frame_for(&[]);
    assert_eq!(
        empty,
        Frame {
            center_mm: [0.0; 3],
            half_extent_mm: 1.0
        }
    );

    // A sphere rendered in its own frame fits inside the tile, with margin.
    let s = icosphere(3, [10.0, -20.0, 30.0], 12.0, Structure::PA);
    let frame = frame_for(&[&s]);
    let img = render(&[&s], Viewpoint::Anterior, &frame, 100);
    let fg = foreground(&img);
    assert!(fg
        .iter()
        .all(|&(x, y)| (1..99).contains(&x) && (1..99).contains(&y)));
    assert!(fg.iter().any(|&(x, _)| x < 5) && fg.iter().any(|&(x, _)| x > 94));
}

#[test]
fn rendering_is_deterministic() {
    let a = icosphere(3, [0.0, 5.0, 0.0], 12.0, Structure::LA);
    let mut b = icosphere(3, [6.0, -5.0, 4.0], 14.0, Structure::Myo);
    // Unknown and missing labels are grey, not a crash.
    b.labels[0] = 200;
    b.labels.truncate(b.labels.len() - 3);
    let frame = frame_for(&[&a, &b]);
    let one = render(&[&a, &b], Viewpoint::Left, &frame, 200);
    let two = render(&[&a, &b], Viewpoint::Left, &frame, 200);
    assert_eq!(one.rgb, two.rgb);
    assert_eq!(encode_png(&one).unwrap(), encode_png(&two).unwrap());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tile.png");
    write_png(&path, &one).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), encode_png(&one).unwrap());
    let err = write_png(&dir.path().join("missing").join("x.png"), &one).unwrap_err();
    assert!(err.to_string().contains("missing"), "{err}");
}

// ---------------------------------------------------------------------------
// Contact sheets
// ---------------------------------------------------------------------------

fn tiles(n: usize) -> Vec<Tile> {
    (0..n)
        .map(|i| {
            let c = [40 + 30 * i as u8, 200 - 20 * i as u8, 90];
            Tile::new(Image::new(150, 120, c), format!("VSD+ToF #{i}"))
        })
        .collect()
}

fn has_text(img: &Image, x: usize, y: usize, w: usize, h: usize) -> bool {
    (y..y + h).any(|yy| (x..x + w).any(|xx| img.pixel(xx, yy) == TEXT))
}

#[test]
fn contact_sheet_lays_tiles_out_in_a_grid() {
    let title = "cohort: 5 samples";
    let t = tiles(5);
    let sheet = contact_sheet(&t, 3, title);
    let layout = sheet_layout(&t, 3, title);
    assert_eq!((layout.columns, layout.rows), (3, 2));
    assert_eq!((sheet.width, sheet.height), (layout.width, layout.height));
    let cell_w = 150.max(text_width("VSD+ToF #0"));
    assert_eq!(layout.cell_width, cell_w);
    // The grid is wider than the title and the legend here.
    assert_eq!(sheet.width, 2 * SHEET_MARGIN + 3 * cell_w + 2 * CELL_GAP);
    // Page background in the corners.
    assert_eq!(sheet.pixel(0, 0), PAGE_BG);
    assert_eq!(sheet.pixel(sheet.width - 1, sheet.height - 1), PAGE_BG);

    for (i, tile) in t.iter().enumerate() {
        let (x, y) = layout.tile_origins[i];
        // Row-major: tile 3 starts the second row under tile 0.
        assert_eq!(x, layout.tile_origins[i % 3].0);
        assert_eq!(
            y,
            layout.tile_origins[0].1 + (i / 3) * (layout.cell_height + CELL_GAP)
        );
        for (dx, dy) in [(0, 0), (149, 119), (75, 60)] {
            assert_eq!(
                sheet.pixel(x + dx, y + dy),
                tile.image.pixel(dx, dy),
                "tile {i}"
            );
        }
        // The caption sits under its tile, inside the cell.
        let (cx, cy) = layout.caption_origins[i];
        assert!(cy >= y + 120);
        assert!(
            has_text(&sheet, cx, cy, text_width(&tile.caption), 16),
            "caption {i}"
        );
        assert!(!has_text(&sheet, x, y, 150, 120));
    }
    // Title on top, legend with every structure colour at the bottom.
    let (tx, ty) = layout.title_origin;
    assert!(has_text(&sheet, tx, ty, text_width(title), 16));
    let (lx, ly) = layout.legend_origin;
    assert!(ly > layout.caption_origins[4].1);
    for s in Structure::ALL {
        let found =
            (ly..ly + 16).any(|y| (lx..sheet.width).any(|x| sheet.pixel(x, y) == s.color()));
        assert!(found, "legend lacks {}", s.name());
    }
    assert!(has_text(&sheet, lx, ly, sheet.width - lx, 16));
    // Deterministic.
    assert_eq!(sheet, contact_sheet(&t, 3, title));
}

#[test]
fn strips_and_column_counts() {
    let t = tiles(5);
    let grid = sheet_layout(&t, 3, "x");
    let strip = sheet_layout(&t, 5, "x");
    assert_eq!((strip.columns, strip.rows), (5, 1));
    assert_eq!(grid.height - strip.height, grid.cell_height + CELL_GAP);
    assert_eq!(strip.width - grid.width, 2 * (grid.cell_width + CELL_GAP));
    assert!(strip
        .tile_origins
        .iter()
        .all(|o| o.1 == strip.tile_origins[0].1));
    // More columns than tiles: a strip; none: one column.
    assert_eq!(contact_sheet(&t, 99, "x"), contact_sheet(&t, 5, "x"));
    let single = sheet_layout(&t, 0, "x");
    assert_eq!((single.columns, single.rows), (1, 5));
    // No tiles: just the title and the legend.
    let empty = contact_sheet(&[], 4, "nothing to show");
    let layout = sheet_layout(&[], 4, "nothing to show");
    assert_eq!((empty.width, empty.height), (layout.width, layout.height));
    assert_eq!(layout.rows, 0);

    // Rendered tiles of one cohort frame.
    let a = icosphere(3, [0.0; 3], 10.0, Structure::LV);
    let b = icosphere(3, [0.0; 3], 20.0, Structure::RV);
    let frame = frame_for(&[&a, &b]);
    let rendered = vec![
        Tile::new(render(&[&a], Viewpoint::Anterior, &frame, 96), "small"),
        Tile::new(render(&[&b], Viewpoint::Anterior, &frame, 96), "large"),
    ];
    let sheet = contact_sheet(&rendered, 2, "same scale");
    let layout = sheet_layout(&rendered, 2, "same scale");
    let count = |i: usize| {
        let (x0, y0) = layout.tile_origins[i];
        (0..96)
            .flat_map(|y| (0..96).map(move |x| (x, y)))
            .filter(|&(x, y)| sheet.pixel(x0 + x, y0 + y) != TILE_BG)
            .count() as f64
    };
    // Twice the radius, four times the area: the tiles share one scale.
    let ratio = count(1) / count(0);
    assert!((ratio - 4.0).abs() < 0.2, "area ratio {ratio}");
}
