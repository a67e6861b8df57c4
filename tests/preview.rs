//! The preview picture: written, decodable, coloured by structure, stable, and
//! independent of how the label map's grid is stored.

use std::path::Path;

use chdmesh::base::anatomy::Structure;
use chdmesh::labelmap::LabelMap;
use chdmesh::picture::slices::{
    outline_color, plan_view, render_preview, sample_panels, write_preview, Panel, Plane,
};
use chdmesh::picture::{encode_png, Image};
use nalgebra::Matrix4;

/// Ellipsoids (centre mm, radii mm, label) painted in order, later ones on top.
const BLOBS: [([f64; 3], [f64; 3], Structure); 7] = [
    ([-10.0, 0.0, -5.0], [19.0, 17.0, 21.0], Structure::Myo),
    ([-10.0, 0.0, -5.0], [13.0, 11.0, 15.0], Structure::LV),
    ([14.0, 12.0, -6.0], [12.0, 9.0, 16.0], Structure::RV),
    ([-6.0, -20.0, 10.0], [15.0, 8.0, 9.0], Structure::LA),
    ([20.0, -8.0, 6.0], [9.0, 11.0, 15.0], Structure::RA),
    ([2.0, -2.0, 18.0], [6.0, 6.0, 14.0], Structure::Ao),
    ([-3.0, 10.0, 18.0], [7.0, 6.0, 12.0], Structure::PA),
];

/// The phantom's label at a world point (mm).
fn phantom_label(p: [f64; 3]) -> u8 {
    let mut label = 0;
    for (c, r, s) in BLOBS {
        let d: f64 = (0..3).map(|a| ((p[a] - c[a]) / r[a]).powi(2)).sum();
        if d <= 1.0 {
            label = s.label();
        }
    }
    label
}

/// Fills a grid with the phantom sampled at each voxel centre.
fn fill(dims: [usize; 3], affine: Matrix4<f64>) -> LabelMap {
    let mut map = LabelMap::new(dims, affine);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let idx = map.index(i, j, k);
                map.data[idx] = phantom_label(map.world([i as f64, j as f64, k as f64]));
            }
        }
    }
    map
}

/// 64^3 at 1.5 mm, axis-aligned, centred on the origin.
fn iso_phantom() -> LabelMap {
    let h = 31.5 * 1.5;
    let mut a = Matrix4::identity() * 1.5;
    a[(3, 3)] = 1.0;
    a[(0, 3)] = -h;
    a[(1, 3)] = -h;
    a[(2, 3)] = -h;
    fill([64; 3], a)
}

/// The isotropic phantom resampled onto a 0.5 x 0.75 x 1.5 mm grid whose
/// voxels nest exactly in the 1.5 mm ones (3 x 2 x 1 fine voxels per coarse
/// voxel): the same label field in world space, stored anisotropically.
fn aniso_phantom() -> LabelMap {
    let iso = iso_phantom();
    let split = [3usize, 2, 1];
    let dims = [0, 1, 2].map(|a| iso.dims[a] * split[a]);
    let mut a = iso.affine;
    for ax in 0..3 {
        let fine = 1.5 / split[ax] as f64;
        a[(ax, ax)] = fine;
        // First fine centre: the coarse voxel's lower face plus half a fine voxel.
        a[(ax, 3)] = iso.affine[(ax, 3)] - 0.75 + fine / 2.0;
    }
    let mut map = LabelMap::new(dims, a);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let idx = map.index(i, j, k);
                map.data[idx] = iso.get(i / split[0], j / split[1], k / split[2]);
            }
        }
    }
    map
}

/// The same phantom stored with permuted and flipped axes: index i runs
/// along world z, j along -x (right to left, like most scanners), k along y.
fn permuted_flipped_phantom() -> LabelMap {
    let s = 1.5;
    let h = 31.5 * s;
    let mut a = Matrix4::zeros();
    a[(2, 0)] = s; // i -> +z
    a[(0, 1)] = -s; // j -> -x
    a[(1, 2)] = s; // k -> +y
    a[(0, 3)] = h;
    a[(1, 3)] = -h;
    a[(2, 3)] = -h;
    a[(3, 3)] = 1.0;
    fill([64; 3], a)
}

/// Pixels of each structure (plain colour or outline shade) in the image.
fn colour_counts(img: &Image) -> [usize; 7] {
    let mut counts = [0; 7];
    for px in img.rgb.chunks(3) {
        for s in Structure::ALL {
            if px == s.color() || px == outline_color(s) {
                counts[s.index()] += 1;
            }
        }
    }
    counts
}

/// Area (mm^2) of each structure over the three sampled panels.
fn panel_areas(map: &LabelMap) -> [f64; 7] {
    let view = plan_view(map);
    let mut areas = [0.0; 7];
    for panel in sample_panels(map, &view, None) {
        for &l in &panel.labels {
            if let Some(s) = Structure::from_label(l) {
                areas[s.index()] += view.mm_per_px * view.mm_per_px;
            }
        }
    }
    areas
}

fn decode(path: &Path) -> (png::OutputInfo, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info, buf)
}

#[test]
fn phantom_has_every_structure() {
    let map = iso_phantom();
    for s in Structure::ALL {
        assert!(map.count(s) > 100, "{s} has {} voxels", map.count(s));
    }
}

#[test]
fn preview_is_written_decodes_and_shows_every_structure() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("phantom.png");
    let map = iso_phantom();
    write_preview(&path, &map, "phantom.nii.gz  Normal").unwrap();

    let img = render_preview(&map, "phantom.nii.gz  Normal");
    let (info, buf) = decode(&path);
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    assert_eq!(
        (info.width as usize, info.height as usize),
        (img.width, img.height)
    );
    assert_eq!(buf, img.rgb, "the PNG holds the rendered pixels");
    assert!(
        img.width > 900 && img.height > 300,
        "{}x{}",
        img.width,
        img.height
    );

    // No temporary file left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("phantom.png")]);

    // Every structure shows in the slices, beyond its legend swatch (16x16).
    let counts = colour_counts(&img);
    for s in Structure::ALL {
        assert!(
            counts[s.index()] > 256 + 200,
            "{s}: {} pixels",
            counts[s.index()]
        );
    }
}

#[test]
fn panels_follow_the_display_conventions() {
    let map = iso_phantom();
    let view = plan_view(&map);
    let panels = sample_panels(&map, &view, None);
    assert_eq!(panels.each_ref().map(|p| p.plane), Plane::ALL);
    assert_eq!(Plane::Axial.edge_letters(), ['R', 'L', 'A', 'P']);
    assert_eq!(Plane::Coronal.edge_letters(), ['R', 'L', 'S', 'I']);
    assert_eq!(Plane::Sagittal.edge_letters(), ['A', 'P', 'S', 'I']);

    // One scale for all panels: square pixels, field of view = bbox + 10 mm.
    for a in 0..3 {
        let ext = view.fov_hi_mm[a] - view.fov_lo_mm[a];
        assert!(ext > 20.0 && ext < 96.0 + 21.0, "axis {a}: {ext} mm");
    }
    let px = |mm: f64| (mm / view.mm_per_px).round() as usize;
    let ext = |a: usize| view.fov_hi_mm[a] - view.fov_lo_mm[a];
    assert_eq!(
        (panels[0].width, panels[0].height),
        (px(ext(0)), px(ext(1)))
    );
    assert_eq!(
        (panels[1].width, panels[1].height),
        (px(ext(0)), px(ext(2)))
    );
    assert_eq!(
        (panels[2].width, panels[2].height),
        (px(ext(1)), px(ext(2)))
    );
    let largest = panels.iter().map(|p| p.width.max(p.height)).max().unwrap();
    assert!((300..=400).contains(&largest), "{largest} px");

    // Orientation: RV / RA (patient right, +x) on the image left of LV in the
    // axial / coronal panel, RV (anterior) above LV in the axial one; PA
    // (anterior) left of LA (posterior) in the sagittal one; Ao above LV.
    let mean_u = |p: &Panel, s: Structure| mean_uv(p, s).0;
    let mean_v = |p: &Panel, s: Structure| mean_uv(p, s).1;
    assert!(mean_u(&panels[0], Structure::RV) < mean_u(&panels[0], Structure::LV));
    assert!(
        mean_v(&panels[0], Structure::RV) < mean_v(&panels[0], Structure::LV),
        "anterior up"
    );
    assert!(mean_u(&panels[1], Structure::RA) < mean_u(&panels[1], Structure::LV));
    assert!(
        mean_v(&panels[1], Structure::Ao) < mean_v(&panels[1], Structure::LV),
        "superior up"
    );
    assert!(
        mean_u(&panels[2], Structure::PA) < mean_u(&panels[2], Structure::LA),
        "anterior left"
    );
    assert!(
        mean_v(&panels[2], Structure::Ao) < mean_v(&panels[2], Structure::LV),
        "superior up"
    );

    // The foreground fills a good part of the panels, not all of them.
    let (fg, all) = panels.iter().fold((0, 0), |(f, a), p| {
        (
            f + p.labels.iter().filter(|&&l| l != 0).count(),
            a + p.labels.len(),
        )
    });
    let frac = fg as f64 / all as f64;
    assert!((0.2..0.9).contains(&frac), "foreground fraction {frac}");
}

#[test]
fn rendering_is_deterministic() {
    let map = iso_phantom();
    let a = encode_png(&render_preview(&map, "t")).unwrap();
    let b = encode_png(&render_preview(&map, "t")).unwrap();
    assert_eq!(a, b);
    let dir = tempfile::tempdir().unwrap();
    let (p, q) = (dir.path().join("a.png"), dir.path().join("b.png"));
    write_preview(&p, &map, "t").unwrap();
    write_preview(&q, &map, "t").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&q).unwrap());
    assert_eq!(std::fs::read(&p).unwrap(), a);
}

#[test]
fn grid_storage_does_not_change_the_picture() {
    let iso = iso_phantom();
    let base = panel_areas(&iso);
    let base_px = colour_counts(&render_preview(&iso, "x"));
    for (name, map) in [
        ("anisotropic", aniso_phantom()),
        ("permuted+flipped", permuted_flipped_phantom()),
    ] {
        let areas = panel_areas(&map);
        let px = colour_counts(&render_preview(&map, "x"));
        for s in Structure::ALL {
            let (a, b) = (base[s.index()], areas[s.index()]);
            let rel = (a - b).abs() / a;
            assert!(
                rel < 0.02,
                "{name} {s}: {b:.0} mm^2 vs {a:.0} mm^2 isotropic"
            );
            let (a, b) = (base_px[s.index()] as f64, px[s.index()] as f64);
            let rel = (a - b).abs() / a;
            assert!(rel < 0.03, "{name} {s}: {b} px vs {a} px isotropic");
        }
    }
}

#[test]
fn empty_map_renders() {
    let map = LabelMap::isotropic([8, 8, 8], 2.0, [0.0; 3]);
    let img = render_preview(&map, "empty");
    assert!(img.width > 0 && img.height > 0);
    assert_eq!(img.rgb.len(), 3 * img.width * img.height);
}

#[test]
fn writing_into_a_missing_directory_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/preview.png");
    let err = write_preview(&path, &iso_phantom(), "t").unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(!path.exists());
}

/// For people: writes the phantom's picture to `$TMPDIR/preview_test.png`.
#[test]
fn write_example_for_inspection() {
    let path = std::env::temp_dir().join("preview_test.png");
    write_preview(&path, &iso_phantom(), "phantom.nii.gz (synthetic)  Normal").unwrap();
    assert!(path.exists());
}

/// Mean column and row of a structure in a panel.
fn mean_uv(p: &Panel, s: Structure) -> (f64, f64) {
    let (mut su, mut sv, mut n) = (0usize, 0usize, 0usize);
    for v in 0..p.height {
        for u in 0..p.width {
            if p.label(u, v) == s.label() {
                su += u;
                sv += v;
                n += 1;
            }
        }
    }
    assert!(n > 0, "{s} missing from the {} panel", p.plane.name());
    (su as f64 / n as f64, sv as f64 / n as f64)
}

#[test]
fn real_heart_renders_in_anatomical_orientation() {
    let Some(map) = crate::util::real_map() else {
        return;
    };
    let view = plan_view(map);
    assert_eq!(view.foreground_voxels, 3_558_373);
    let panels = sample_panels(map, &view, None);
    let largest = panels.iter().map(|p| p.width.max(p.height)).max().unwrap();
    assert!((300..=400).contains(&largest), "{largest} px");

    // The file stores x from patient right to left (negative x spacing); the
    // picture must still show patient right on the image left.
    let [axial, coronal, sagittal] = &panels;
    assert!(
        mean_uv(axial, Structure::RA).0 < mean_uv(axial, Structure::LV).0,
        "axial: RA left of LV"
    );
    assert!(
        mean_uv(axial, Structure::RV).1 < mean_uv(axial, Structure::LA).1,
        "axial: RV above LA"
    );
    assert!(
        mean_uv(coronal, Structure::RA).0 < mean_uv(coronal, Structure::LV).0,
        "coronal: RA left of LV"
    );
    assert!(
        mean_uv(coronal, Structure::PA).1 < mean_uv(coronal, Structure::LV).1,
        "coronal: PA above LV"
    );
    assert!(
        mean_uv(sagittal, Structure::RV).0 < mean_uv(sagittal, Structure::LA).0,
        "sagittal: RV left of LA"
    );
    assert!(
        mean_uv(sagittal, Structure::PA).1 < mean_uv(sagittal, Structure::RV).1,
        "sagittal: PA above RV"
    );

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("wh.png");
    write_preview(&out, map, "wh.nii.gz  Normal").unwrap();
    let (info, buf) = decode(&out);
    let img = Image {
        width: info.width as usize,
        height: info.height as usize,
        rgb: buf,
    };
    let counts = colour_counts(&img);
    for s in Structure::ALL {
        assert!(
            counts[s.index()] > 256 + 200,
            "{s}: {} pixels",
            counts[s.index()]
        );
    }
    let fg: usize = counts.iter().sum();
    let frac = fg as f64 / (img.width * img.height) as f64;
    assert!(frac > 0.1, "structures cover {frac} of the picture");
}
