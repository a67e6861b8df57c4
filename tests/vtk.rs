//! Mesh file I/O (`chdmesh::mesh::io`) and svMultiPhysics folders
//! (`chdmesh::export::mesh_complete`): round trips, the real template, bad files, and
//! mesh-complete parent tets.
//!
//! `samples_for_pyvista` also writes deterministic files into
//! `target/vtk-samples/` for `tests/python/test_vtk_pyvista.py`.

use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};

use crate::util::{real_data, WH_TEMPLATE};
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::export::mesh_complete::write_mesh_complete;
use chdmesh::mesh::io::{
    read_surface, read_volume, write_stl, write_vtp, write_vtu, SurfaceArrays,
};
use chdmesh::mesh::{TetMesh, TriMesh};

/// An n x n x n grid of unit cubes (edge `h` mm, offset so coordinates are
/// not round numbers), each split into 6 Kuhn tets along its main diagonal
/// (conforming across cubes), all positively oriented in VTK's corner order.
/// Region: 1 for x < half, 5 otherwise.
fn cube_grid(n: usize, h: f64) -> TetMesh {
    let idx = |i: usize, j: usize, k: usize| (i + (n + 1) * (j + (n + 1) * k)) as u32;
    let mut m = TetMesh::default();
    for k in 0..=n {
        for j in 0..=n {
            for i in 0..=n {
                m.vertices.push([
                    0.1 + h * i as f64,
                    -3.7 + h * j as f64,
                    1.0 / 3.0 + h * k as f64,
                ]);
            }
        }
    }
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                for p in perms {
                    let mut c = [i, j, k];
                    let mut tet = [idx(c[0], c[1], c[2]); 4];
                    for (s, &ax) in p.iter().enumerate() {
                        c[ax] += 1;
                        tet[s + 1] = idx(c[0], c[1], c[2]);
                    }
                    if signed_volume(&m.vertices, tet) < 0.0 {
                        tet.swap(2, 3);
                    }
                    m.tets.push(tet);
                    m.regions.push(if 2 * i < n { 1 } else { 5 });
                }
            }
        }
    }
    m
}

fn signed_volume(v: &[[f64; 3]], t: [u32; 4]) -> f64 {
    let [a, b, c, d] = t.map(|i| v[i as usize]);
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let z = [d[0] - a[0], d[1] - a[1], d[2] - a[2]];
    (u[0] * (w[1] * z[2] - w[2] * z[1]) - u[1] * (w[0] * z[2] - w[2] * z[0])
        + u[2] * (w[0] * z[1] - w[1] * z[0]))
        / 6.0
}

/// The boundary faces of a tet mesh (faces of exactly one tet), outward,
/// grouped by the box side they lie on, each as its own TriMesh with its own
/// vertex numbering (reversed order, to exercise the coordinate matching).
fn box_sides(m: &TetMesh) -> Vec<(String, TriMesh)> {
    use std::collections::HashMap;
    let mut count: HashMap<[u32; 3], (usize, [u32; 3])> = HashMap::new();
    for t in &m.tets {
        // VTK tet faces with outward orientation for a positive tet.
        for f in [
            [t[0], t[2], t[1]],
            [t[0], t[1], t[3]],
            [t[1], t[2], t[3]],
            [t[0], t[3], t[2]],
        ] {
            let mut k = f;
            k.sort_unstable();
            count.entry(k).or_insert((0, f)).0 += 1;
        }
    }
    let mut faces: Vec<[u32; 3]> = count
        .values()
        .filter(|(c, _)| *c == 1)
        .map(|(_, f)| *f)
        .collect();
    faces.sort_unstable();
    let (lo, hi) = bounds(&m.vertices);
    let names = [
        "wall_xmin",
        "wall_xmax",
        "wall_ymin",
        "wall_ymax",
        "wall_zmin",
        "cap_zmax",
    ];
    let mut out = Vec::new();
    for (s, name) in names.iter().enumerate() {
        let (ax, val) = (s / 2, if s % 2 == 0 { lo[s / 2] } else { hi[s / 2] });
        let sel: Vec<[u32; 3]> = faces
            .iter()
            .copied()
            .filter(|f| f.iter().all(|&i| m.vertices[i as usize][ax] == val))
            .collect();
        let whole = TriMesh {
            vertices: m.vertices.clone(),
            triangles: sel.clone(),
            labels: vec![(s + 1) as u8; sel.len()],
        };
        let mut part = whole.filter_faces(|_| true);
        part.vertices.reverse();
        let nv = part.vertices.len() as u32;
        for t in &mut part.triangles {
            *t = t.map(|i| nv - 1 - i);
        }
        out.push((name.to_string(), part));
    }
    out
}

fn bounds(v: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in v {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// A closed surface with awkward coordinates: the boundary of the grid with labels.
fn sample_surface() -> TriMesh {
    let grid = cube_grid(2, 1.25);
    let sides = box_sides(&grid);
    let mut m = TriMesh::merge(&sides.into_iter().map(|(_, m)| m).collect::<Vec<_>>());
    m.remove_duplicate_vertices();
    // Coordinates that do not survive a decimal round trip by accident.
    for v in &mut m.vertices {
        for x in v.iter_mut() {
            *x = *x * std::f64::consts::PI + 1e-13;
        }
    }
    m
}

fn bits(v: &[[f64; 3]]) -> Vec<[u64; 3]> {
    v.iter().map(|p| p.map(f64::to_bits)).collect()
}

#[test]
fn vtp_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.vtp");
    let m = sample_surface();
    assert!(m.is_closed());
    assert!(m.labels.iter().any(|&l| l != m.labels[0]));
    write_vtp(&path, &m, &SurfaceArrays::default()).unwrap();
    let text = fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("compressor=\"vtkZLibDataCompressor\""),
        "not compressed"
    );
    assert!(text.contains("Name=\"Units\""), "no field data");
    let back = read_surface(&path, LabelConvention::ImageChd).unwrap();
    assert_eq!(bits(&back.vertices), bits(&m.vertices));
    assert_eq!(back.triangles, m.triangles);
    assert_eq!(back.labels, m.labels);
    // The convention does not apply to StructureId (always internal).
    let back = read_surface(&path, LabelConvention::Mmwhs).unwrap();
    assert_eq!(back.labels, m.labels);
}

#[test]
fn vtu_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.vtu");
    let mut m = cube_grid(3, 0.7);
    for v in &mut m.vertices {
        v[0] = v[0].exp();
    }
    write_vtu(&path, &m).unwrap();
    let back = read_volume(&path).unwrap();
    assert_eq!(bits(&back.vertices), bits(&m.vertices));
    assert_eq!(back.tets, m.tets);
    assert_eq!(back.regions, m.regions);
    assert!(m.tets.iter().all(|&t| signed_volume(&m.vertices, t) > 0.0));
    // A tet .vtu is not a surface.
    let err = read_surface(&path, LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(err.contains("v.vtu") && err.contains("type 10"), "{err}");
}

#[test]
fn stl_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.stl");
    let m = sample_surface();
    write_stl(&path, &m).unwrap();
    let back = read_surface(&path, LabelConvention::ImageChd).unwrap();
    let as_f32: Vec<[f64; 3]> = m
        .vertices
        .iter()
        .map(|v| v.map(|x| x as f32 as f64))
        .collect();
    assert_eq!(back.vertices.len(), m.vertices.len(), "welding");
    assert_eq!(back.triangles.len(), m.triangles.len());
    for (a, b) in back.triangles.iter().zip(&m.triangles) {
        for k in 0..3 {
            assert_eq!(back.vertices[a[k] as usize], as_f32[b[k] as usize]);
        }
    }
    assert!(back.labels.iter().all(|&l| l == 0));
    assert!(back.is_closed());

    // ASCII STL: one tetrahedron's surface.
    let ascii = dir.path().join("a.stl");
    let p = ["0 0 0", "1 0 0", "0 1 0", "0 0 1"];
    let mut s = String::from("solid t\n");
    for f in [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]] {
        s += "facet normal 0 0 0\nouter loop\n";
        for i in f {
            s += &format!("vertex {}\n", p[i]);
        }
        s += "endloop\nendfacet\n";
    }
    s += "endsolid t\n";
    fs::write(&ascii, s).unwrap();
    let t = read_surface(&ascii, LabelConvention::ImageChd).unwrap();
    assert_eq!((t.vertices.len(), t.triangles.len()), (4, 4));
    assert!(t.is_closed() && t.is_outward());

    // A binary STL whose count is smaller (or larger) than its data is
    // damaged: an error, never a short read.
    let mut bytes = fs::read(&path).unwrap();
    let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap());
    for count in [n - 1, n + 1] {
        bytes[80..84].copy_from_slice(&count.to_le_bytes());
        let bad = dir.path().join(format!("count{count}.stl"));
        fs::write(&bad, &bytes).unwrap();
        let e = read_surface(&bad, LabelConvention::ImageChd)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("count{count}.stl")) && e.contains("header says"),
            "{e}"
        );
    }
    // Exporters often start a binary header with "solid": read as binary,
    // and a lying count is still an error.
    let mut solid = fs::read(&path).unwrap();
    solid[..80].copy_from_slice(&[b"solid exported".as_slice(), &[b' '; 66]].concat());
    let named = dir.path().join("solid-header.stl");
    fs::write(&named, &solid).unwrap();
    let back = read_surface(&named, LabelConvention::ImageChd).unwrap();
    assert_eq!(back.triangles.len(), m.triangles.len());
    solid[80..84].copy_from_slice(&(n - 1).to_le_bytes());
    fs::write(&named, &solid).unwrap();
    let e = read_surface(&named, LabelConvention::ImageChd)
        .unwrap_err()
        .to_string();
    assert!(e.contains("header says"), "{e}");
}

#[test]
fn real_template() {
    let Some(path) = real_data(WH_TEMPLATE) else {
        return;
    };
    let t0 = std::time::Instant::now();
    let m = read_surface(&path, LabelConvention::Mmwhs).unwrap();
    eprintln!("read {} in {:?}", path.display(), t0.elapsed());
    assert_eq!(m.vertices.len(), 22_827);
    assert_eq!(m.triangles.len(), 45_626);
    assert_eq!(m.label_set(), vec![1, 2, 3, 4, 5, 6, 7]);
    for l in 1..=7u8 {
        let s = m.submesh(l);
        assert_eq!(s.triangles.len(), 6_518, "label {l}");
        assert_eq!(s.vertices.len(), 3_261, "label {l}");
        assert!(s.is_closed(), "label {l} not closed");
        assert!(s.consistently_oriented(), "label {l}");
    }
    // Unit-cube coordinates (FACTS.md).
    let (lo, hi) = bounds(&m.vertices);
    assert!(
        (lo[0] - 0.1536).abs() < 1e-3 && (hi[2] - 0.8278).abs() < 1e-3,
        "{lo:?} {hi:?}"
    );
    // MMWHS order: RegionId 1 is Myo (internal 5), 3 is LV (internal 1).
    let raw = read_surface(&path, LabelConvention::ImageChd).unwrap();
    for (a, b) in raw.labels.iter().zip(&m.labels) {
        assert_eq!(LabelConvention::Mmwhs.to_internal(*a as i64), Some(*b));
    }
    // What we write of it reads back identically.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.vtp");
    write_vtp(&out, &m, &SurfaceArrays::default()).unwrap();
    let back = read_surface(&out, LabelConvention::Mmwhs).unwrap();
    assert_eq!(bits(&back.vertices), bits(&m.vertices));
    assert_eq!((back.triangles, back.labels), (m.triangles, m.labels));
}

/// An ASCII PolyData file with the given pieces of text.
fn ascii_vtp(npoints: usize, points: &str, npolys: usize, conn: &str, offsets: &str) -> String {
    format!(
        r#"<?xml version="1.0"?>
<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian">
  <PolyData>
    <Piece NumberOfPoints="{npoints}" NumberOfPolys="{npolys}">
      <Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">{points}</DataArray></Points>
      <Polys>
        <DataArray type="Int64" Name="connectivity" format="ascii">{conn}</DataArray>
        <DataArray type="Int64" Name="offsets" format="ascii">{offsets}</DataArray>
      </Polys>
    </Piece>
  </PolyData>
</VTKFile>
"#
    )
}

fn expect_err(path: &Path, bytes: &[u8], cause: &str) {
    fs::write(path, bytes).unwrap();
    let err = match path.extension().and_then(|e| e.to_str()) {
        Some("vtu") => read_volume(path).map(|_| ()),
        _ => read_surface(path, LabelConvention::ImageChd).map(|_| ()),
    }
    .expect_err(&format!("{} should not read", path.display()))
    .to_string();
    let name = path.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(name), "error does not name the file: {err}");
    assert!(
        err.to_lowercase().contains(&cause.to_lowercase()),
        "error for {name} lacks '{cause}': {err}"
    );
}

#[test]
fn bad_files_name_the_file_and_cause() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let pts = "0 0 0 1 0 0 0 1 0 0 0 1";
    // Sanity: the good ASCII file reads.
    let good = d.join("good.vtp");
    fs::write(&good, ascii_vtp(4, pts, 2, "0 1 2 0 1 3", "3 6")).unwrap();
    assert_eq!(
        read_surface(&good, LabelConvention::ImageChd)
            .unwrap()
            .triangles
            .len(),
        2
    );

    expect_err(&d.join("empty.vtp"), b"", "empty");
    expect_err(&d.join("empty.stl"), b"", "empty");
    expect_err(&d.join("empty.vtu"), b"", "empty");
    expect_err(
        &d.join("garbage.vtp"),
        b"\x00\x01 this is not xml \xff\xfe",
        "",
    );
    expect_err(
        &d.join("notvtk.vtp"),
        b"<html><body>hi</body></html>",
        "not a VTK",
    );
    expect_err(&d.join("mesh.obj"), b"v 0 0 0\n", "unknown");
    expect_err(
        &d.join("nan.vtp"),
        ascii_vtp(4, "0 0 0 1 0 nan 0 1 0 0 0 1", 1, "0 1 2", "3").as_bytes(),
        "non-finite",
    );
    expect_err(
        &d.join("range.vtp"),
        ascii_vtp(4, pts, 1, "0 1 7", "3").as_bytes(),
        "out of range",
    );
    expect_err(
        &d.join("quad.vtp"),
        ascii_vtp(4, pts, 1, "0 1 2 3", "4").as_bytes(),
        "4 vertices",
    );
    expect_err(
        &d.join("nocells.vtp"),
        ascii_vtp(4, pts, 0, "", "").as_bytes(),
        "no triangles",
    );
    expect_err(
        &d.join("shortpts.vtp"),
        ascii_vtp(4, "0 0 0 1", 1, "0 1 2", "3").as_bytes(),
        "coordinates",
    );

    // Truncated and corrupted binary files written by us.
    let m = sample_surface();
    let src = d.join("src.vtp");
    write_vtp(&src, &m, &SurfaceArrays::default()).unwrap();
    let bytes = fs::read(&src).unwrap();
    expect_err(&d.join("truncated.vtp"), &bytes[..bytes.len() / 2], "");
    expect_err(
        &d.join("truncated_end.vtp"),
        &bytes[..bytes.len() - 30],
        "truncated",
    );
    let mut flipped = String::from_utf8(bytes.clone()).unwrap();
    let at = flipped.find("Name=\"Points\"").unwrap();
    let data_at = at + flipped[at..].find('>').unwrap() + 20;
    flipped.replace_range(data_at..data_at + 8, "!!!!!!!!");
    expect_err(&d.join("badbase64.vtp"), flipped.as_bytes(), "base64");

    // Volumes.
    let vol = cube_grid(1, 1.0);
    let vsrc = d.join("src.vtu");
    write_vtu(&vsrc, &vol).unwrap();
    let vbytes = fs::read(&vsrc).unwrap();
    expect_err(
        &d.join("truncated.vtu"),
        &vbytes[..vbytes.len() * 2 / 3],
        "",
    );
    expect_err(&d.join("surface.vtu"), &bytes, "UnstructuredGrid");
    let err = read_volume(&good).unwrap_err().to_string();
    assert!(err.contains("good.vtp") && err.contains(".vtu"), "{err}");

    // Binary STL cut short.
    let stl = d.join("src.stl");
    write_stl(&stl, &m).unwrap();
    let sb = fs::read(&stl).unwrap();
    expect_err(&d.join("truncated.stl"), &sb[..sb.len() - 25], "");
    // NaN in a binary STL.
    let mut nan = sb.clone();
    nan[84 + 12..84 + 16].copy_from_slice(&f32::NAN.to_le_bytes());
    expect_err(&d.join("nan.stl"), &nan, "non-finite");
}

#[test]
fn point_region_ids_label_faces() {
    let dir = tempfile::tempdir().unwrap();
    let with_pd = |rid: &str| {
        ascii_vtp(4, "0 0 0 1 0 0 0 1 0 0 0 1", 2, "0 1 2 1 2 3", "3 6").replace(
            "<Points>",
            &format!("<PointData><DataArray type=\"Float64\" Name=\"RegionId\" format=\"ascii\">{rid}</DataArray></PointData><Points>"),
        )
    };
    let ok = dir.path().join("ok.vtp");
    fs::write(&ok, with_pd("3 3 3 3")).unwrap();
    // MMWHS 3 = LV = internal 1.
    assert_eq!(
        read_surface(&ok, LabelConvention::Mmwhs).unwrap().labels,
        vec![1, 1]
    );
    assert_eq!(
        read_surface(&ok, LabelConvention::ImageChd).unwrap().labels,
        vec![3, 3]
    );
    expect_err(
        &dir.path().join("mixed.vtp"),
        with_pd("3 3 3 2").as_bytes(),
        "mixes",
    );
    expect_err(
        &dir.path().join("badlabel.vtp"),
        with_pd("9 9 9 9").as_bytes(),
        "not a label",
    );
}

/// Checks a mesh-complete folder: every face's GlobalElementID names a tet
/// holding its nodes, GlobalNodeID coordinates are bit-identical.
fn check_mesh_complete(dir: &Path, vol: &TetMesh, sides: &[(String, TriMesh)]) {
    let v = read_volume(&dir.join("mesh-complete.mesh.vtu")).unwrap();
    assert_eq!(bits(&v.vertices), bits(&vol.vertices));
    assert_eq!(v.tets, vol.tets);
    let mut files: Vec<PathBuf> = sides
        .iter()
        .map(|(n, _)| dir.join("mesh-surfaces").join(format!("{n}.vtp")))
        .collect();
    files.push(dir.join("mesh-complete.exterior.vtp"));
    files.push(dir.join("walls_combined.vtp"));
    let total: usize = sides.iter().map(|(_, m)| m.triangles.len()).sum();
    for f in &files {
        let (gnid, geid) = ids_of(f);
        let s = read_surface(f, LabelConvention::ImageChd).unwrap();
        assert_eq!(gnid.len(), s.vertices.len());
        assert_eq!(geid.len(), s.triangles.len());
        for (p, &g) in s.vertices.iter().zip(&gnid) {
            assert!(g >= 1 && g as usize <= vol.vertices.len());
            assert_eq!(
                p.map(f64::to_bits),
                vol.vertices[g as usize - 1].map(f64::to_bits)
            );
        }
        for (t, &e) in s.triangles.iter().zip(&geid) {
            assert!(e >= 1 && e as usize <= vol.tets.len(), "{}", f.display());
            let tet: HashSet<u32> = vol.tets[e as usize - 1].iter().copied().collect();
            for &i in t {
                assert!(
                    tet.contains(&(gnid[i as usize] as u32 - 1)),
                    "{}: face not in its parent tet",
                    f.display()
                );
            }
        }
        if f.ends_with("mesh-complete.exterior.vtp") {
            assert_eq!(s.triangles.len(), total);
            assert!(s.is_closed(), "exterior not closed");
            assert_eq!(s.vertices.len(), s.filter_faces(|_| true).vertices.len());
        }
        if f.ends_with("walls_combined.vtp") {
            let caps: usize = sides
                .iter()
                .filter(|(n, _)| n.starts_with("cap"))
                .map(|(_, m)| m.triangles.len())
                .sum();
            assert_eq!(s.triangles.len(), total - caps);
        }
    }
}

/// GlobalNodeID and GlobalElementID of a face file written by the crate
/// (the reader exposes only labels, so the two id arrays are decoded here).
fn ids_of(path: &Path) -> (Vec<i64>, Vec<i64>) {
    let text = fs::read_to_string(path).unwrap();
    let array = |name: &str| {
        let at = text
            .find(&format!("Name=\"{name}\""))
            .unwrap_or_else(|| panic!("{}: no {name}", path.display()));
        assert!(text[..at]
            .rfind("<DataArray")
            .map(|s| text[s..at].contains("type=\"Int32\""))
            .unwrap());
        let start = at + text[at..].find('>').unwrap() + 1;
        let end = start + text[start..].find('<').unwrap();
        decode_zlib_i32(text[start..end].trim())
    };
    (array("GlobalNodeID"), array("GlobalElementID"))
}

/// Decodes one vtkio inline binary zlib array (UInt64 header, base64 header
/// and data encoded separately) of Int32 values.
fn decode_zlib_i32(b64: &str) -> Vec<i64> {
    use base64::Engine;
    use std::io::Read;
    let e = base64::engine::general_purpose::STANDARD;
    // Split at padding into separately encoded streams.
    let mut bytes = Vec::new();
    let mut seg = String::new();
    let chars: Vec<char> = b64.chars().filter(|c| !c.is_whitespace()).collect();
    let mut i = 0;
    while i < chars.len() {
        seg.push(chars[i]);
        if chars[i] == '=' && (i + 1 == chars.len() || chars[i + 1] != '=') {
            bytes.extend(e.decode(&seg).unwrap());
            seg.clear();
        }
        i += 1;
    }
    if !seg.is_empty() {
        bytes.extend(e.decode(&seg).unwrap());
    }
    let u = |k: usize| u64::from_le_bytes(bytes[8 * k..8 * k + 8].try_into().unwrap()) as usize;
    let nb = u(0);
    let mut pos = 8 * (3 + nb);
    let mut out = Vec::new();
    for b in 0..nb {
        let c = u(3 + b);
        flate2::read::ZlibDecoder::new(&bytes[pos..pos + c])
            .read_to_end(&mut out)
            .unwrap();
        pos += c;
    }
    out.chunks_exact(4)
        .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as i64)
        .collect()
}

#[test]
fn mesh_complete_names_parent_tets() {
    let vol = cube_grid(3, 0.9);
    let sides = box_sides(&vol);
    assert_eq!(
        sides.iter().map(|(_, m)| m.triangles.len()).sum::<usize>(),
        6 * 9 * 2
    );
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("mc");
    write_mesh_complete(&dir, &vol, &sides).unwrap();
    check_mesh_complete(&dir, &vol, &sides);
    // Nothing but the folder itself is left beside it (no temporary folder).
    let names: Vec<String> = fs::read_dir(root.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["mc"]);
    // A non-empty folder is never overwritten.
    let err = write_mesh_complete(&dir, &vol, &sides)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not empty"), "{err}");
    // An empty one is replaced.
    let empty = root.path().join("empty");
    fs::create_dir(&empty).unwrap();
    write_mesh_complete(&empty, &vol, &sides).unwrap();
    assert!(empty.join("mesh-surfaces/cap_zmax.vtp").is_file());

    // A face that is not a tet face (three far corners of one wall), and a
    // vertex that is not a node.
    let mut bad = sides.clone();
    let wall = &mut bad[0].1;
    let far = |f: &dyn Fn(&[f64; 3]) -> f64| {
        (0..wall.vertices.len() as u32)
            .min_by(|&a, &b| {
                f(&wall.vertices[a as usize]).total_cmp(&f(&wall.vertices[b as usize]))
            })
            .unwrap()
    };
    let big = [
        far(&|v| v[1] + v[2]),
        far(&|v| -v[1] + v[2]),
        far(&|v| v[1] - v[2]),
    ];
    wall.triangles[0] = big;
    let bad_dir = root.path().join("bad");
    let e = write_mesh_complete(&bad_dir, &vol, &bad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("wall_xmin") && e.contains("not a face of any tet"),
        "{e}"
    );
    assert!(!bad_dir.exists());
    let mut off = sides.clone();
    off[1].1.vertices[0][0] += 1e-9;
    let e = write_mesh_complete(&bad_dir, &vol, &off)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a volume node"), "{e}");
    assert!(!bad_dir.exists());
    // The interior face between two tets: parent is the lower tet.
    let t0 = vol.tets[0];
    let interior = TriMesh {
        vertices: vec![
            vol.vertices[t0[0] as usize],
            vol.vertices[t0[1] as usize],
            vol.vertices[t0[2] as usize],
        ],
        triangles: vec![[0, 1, 2]],
        labels: vec![1],
    };
    let idir = root.path().join("interior");
    write_mesh_complete(&idir, &vol, &[("inner".into(), interior)]).unwrap();
    let (_, geid) = ids_of(&idir.join("mesh-surfaces/inner.vtp"));
    assert_eq!(geid, vec![1]);
}

/// Deterministic sample files for tests/python/test_vtk_pyvista.py.
#[test]
fn samples_for_pyvista() {
    let Some(template_file) = real_data(WH_TEMPLATE) else {
        return;
    };
    let out = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join("vtk-samples");
    fs::create_dir_all(&out).unwrap();
    let vol = cube_grid(4, 2.5);
    write_vtu(&out.join("grid.vtu"), &vol).unwrap();
    write_vtp(
        &out.join("surface.vtp"),
        &sample_surface(),
        &SurfaceArrays::default(),
    )
    .unwrap();
    let template = read_surface(&template_file, LabelConvention::Mmwhs).unwrap();
    write_vtp(
        &out.join("template.vtp"),
        &template,
        &SurfaceArrays::default(),
    )
    .unwrap();
    write_stl(&out.join("template_lv.stl"), &template.submesh(1)).unwrap();
    let sides = box_sides(&vol);
    let mc = out.join("mesh-complete");
    if mc.exists() {
        fs::remove_dir_all(&mc).unwrap();
    }
    write_mesh_complete(&mc, &vol, &sides).unwrap();
    check_mesh_complete(&mc, &vol, &sides);
    let counts = format!(
        "{{\"grid\": [{}, {}], \"surface_faces\": {}, \"template\": [{}, {}], \"sides\": {}}}\n",
        vol.vertices.len(),
        vol.tets.len(),
        sample_surface().triangles.len(),
        template.vertices.len(),
        template.triangles.len(),
        sides.len()
    );
    chdmesh::base::fsutil::write_atomic(&out.join("expected.json"), counts.as_bytes()).unwrap();
}

/// Truncations and byte changes at many places never panic: each read is
/// Ok or an error naming the file.
#[test]
fn damaged_files_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("ours.vtp");
    write_vtp(&ours, &sample_surface(), &SurfaceArrays::default()).unwrap();
    let vol = dir.path().join("ours.vtu");
    write_vtu(&vol, &cube_grid(1, 1.0)).unwrap();
    let mut sources: Vec<(String, Vec<u8>)> = vec![
        ("ours.vtp".into(), fs::read(&ours).unwrap()),
        ("ours.vtu".into(), fs::read(&vol).unwrap()),
    ];
    for (name, bytes) in VTK_WRITTEN
        .iter()
        .filter(|(n, _)| n.contains("zlib") || n.starts_with("appended"))
    {
        sources.push((name.to_string(), bytes.to_vec()));
    }
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let mut cases = 0;
    for (name, bytes) in &sources {
        for k in 0..40 {
            let mut b = bytes.clone();
            if k % 2 == 0 {
                b.truncate((next() as usize) % b.len());
            } else {
                for _ in 0..1 + k % 5 {
                    let at = (next() as usize) % b.len();
                    b[at] = next() as u8;
                }
            }
            let path = dir.path().join(format!("d{k}_{name}"));
            fs::write(&path, &b).unwrap();
            let r = std::panic::catch_unwind(|| {
                if name.ends_with(".vtu") {
                    read_volume(&path).map(|_| ())
                } else {
                    read_surface(&path, LabelConvention::Mmwhs).map(|_| ())
                }
            });
            match r {
                Err(_) => panic!("reading {} panicked", path.display()),
                Ok(Err(e)) => assert!(e.to_string().contains(&format!("d{k}_{name}")), "{e}"),
                Ok(Ok(())) => {}
            }
            cases += 1;
        }
    }
    assert!(cases > 300);
}

/// Every encoding VTK 9 writes reads to the same mesh: PolyData as a surface
/// (point RegionId 3 in MMWHS = LV = internal 1), UnstructuredGrid as a
/// volume (ModelRegionID 2).
#[test]
fn reads_what_vtk_writes() {
    let dir = tempfile::tempdir().unwrap();
    let pts = [
        [0.0, 0.0, 0.0],
        [1.5, 0.0, 0.0],
        [0.0, 1.25, 0.0],
        [0.0, 0.0, 1.0 / 3.0],
    ];
    let mut seen = 0;
    for (name, bytes) in VTK_WRITTEN {
        let path = dir.path().join(name);
        fs::write(&path, bytes).unwrap();
        let want: Vec<[f64; 3]> = if name.contains("f32") {
            pts.iter().map(|p| p.map(|x| x as f32 as f64)).collect()
        } else if name.starts_with("ascii") {
            // Decimal text: checked to 1e-15 below.
            read_surface_or_volume_points(&path)
        } else {
            pts.to_vec()
        };
        if name.ends_with(".vtp") {
            let m = read_surface(&path, LabelConvention::Mmwhs)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(bits(&m.vertices), bits(&want), "{name}");
            assert_eq!(
                m.triangles,
                vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
                "{name}"
            );
            assert_eq!(m.labels, vec![1; 4], "{name}");
            assert!(m.is_closed() && m.is_outward(), "{name}");
        } else {
            let m = read_volume(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(bits(&m.vertices), bits(&want), "{name}");
            assert_eq!((m.tets, m.regions), (vec![[0, 1, 2, 3]], vec![2]), "{name}");
        }
        seen += 1;
    }
    assert_eq!(seen, VTK_WRITTEN.len());
    // ASCII points are decimal: within 1 ulp-ish of the binary values.
    for (name, bytes) in VTK_WRITTEN.iter().filter(|(n, _)| n.starts_with("ascii")) {
        let path = dir.path().join(name);
        fs::write(&path, bytes).unwrap();
        for (p, q) in read_surface_or_volume_points(&path).iter().zip(&pts) {
            for a in 0..3 {
                assert!((p[a] - q[a]).abs() < 1e-15, "{name}: {p:?} vs {q:?}");
            }
        }
    }
}

fn read_surface_or_volume_points(path: &Path) -> Vec<[f64; 3]> {
    if path.extension().unwrap() == "vtu" {
        read_volume(path).unwrap().vertices
    } else {
        read_surface(path, LabelConvention::Mmwhs).unwrap().vertices
    }
}

/// Files written by VTK 9.7 (vtkXMLPolyDataWriter / vtkXMLUnstructuredGridWriter via
/// pyvista's venv) in every encoding: a tetrahedron's surface (point RegionId
/// Float64 = 3, cell Face_ID) and one tet (cell ModelRegionID Int32 = 2).
const VTK_WRITTEN: &[(&str, &[u8])] = &[
    ("ascii_none_u32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22 NumberOfVerts=\x220\x22 NumberOfLines=\x220\x22 NumberOfStrips=\x220\x22 NumberOfPolys=\x224\x22>\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22ascii\x22 RangeMin=\x223\x22 RangeMax=\x223\x22>\n          3 3 3 3\n        </DataArray>\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22ascii\x22 RangeMin=\x220\x22 RangeMax=\x222\x22>\n          0 1 0 2\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22ascii\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          0 0 0 1.5 0 0\n          0 1.25 0 0 0 0.3333333333333333\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22ascii\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n        </DataArray>\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22ascii\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          0 2 1 0 1 3\n          1 2 3 0 3 2\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22ascii\x22 RangeMin=\x223\x22 RangeMax=\x2212\x22>\n          3 6 9 12\n        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n"),
    ("binary_none_u32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22 NumberOfVerts=\x220\x22 NumberOfLines=\x220\x22 NumberOfStrips=\x220\x22 NumberOfPolys=\x224\x22>\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x223\x22>\n          IAAAAAAAAAAAAAhAAAAAAAAACEAAAAAAAAAIQAAAAAAAAAhA\n        </DataArray>\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x222\x22>\n          IAAAAAAAAAAAAAAAAAAAAAAA8D8AAAAAAAAAAAAAAAAAAABA\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          YAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPg/AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA9D8AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABVVVVVVVXVPw==\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAA==\n        </DataArray>\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          YAAAAAAAAAAAAAAAAgAAAAAAAAABAAAAAAAAAAAAAAAAAAAAAQAAAAAAAAADAAAAAAAAAAEAAAAAAAAAAgAAAAAAAAADAAAAAAAAAAAAAAAAAAAAAwAAAAAAAAACAAAAAAAAAA==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x2212\x22>\n          IAAAAAMAAAAAAAAABgAAAAAAAAAJAAAAAAAAAAwAAAAAAAAA\n        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n"),
    ("binary_none_u64_f32_be.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x221.0\x22 byte_order=\x22BigEndian\x22 header_type=\x22UInt64\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22 NumberOfVerts=\x220\x22 NumberOfLines=\x220\x22 NumberOfStrips=\x220\x22 NumberOfPolys=\x224\x22>\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x223\x22>\n          AAAAAAAAACBACAAAAAAAAEAIAAAAAAAAQAgAAAAAAABACAAAAAAAAA==\n        </DataArray>\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x222\x22>\n          AAAAAAAAACAAAAAAAAAAAD/wAAAAAAAAAAAAAAAAAABAAAAAAAAAAA==\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float32\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          AAAAAAAAADAAAAAAAAAAAAAAAAA/wAAAAAAAAAAAAAAAAAAAP6AAAAAAAAAAAAAAAAAAAD6qqqs=\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAA=\n        </DataArray>\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          AAAAAAAAAGAAAAAAAAAAAAAAAAAAAAACAAAAAAAAAAEAAAAAAAAAAAAAAAAAAAABAAAAAAAAAAMAAAAAAAAAAQAAAAAAAAACAAAAAAAAAAMAAAAAAAAAAAAAAAAAAAADAAAAAAAAAAI=\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x2212\x22>\n          AAAAAAAAACAAAAAAAAAAAwAAAAAAAAAGAAAAAAAAAAkAAAAAAAAADA==\n        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n"),
    ("binary_zlib_u32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22 NumberOfVerts=\x220\x22 NumberOfLines=\x220\x22 NumberOfStrips=\x220\x22 NumberOfPolys=\x224\x22>\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x223\x22>\n          AQAAAACAAAAgAAAAEAAAAA==eF5jYAABDgcGHDQADuABIQ==\n        </DataArray>\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x222\x22>\n          AQAAAACAAAAgAAAAEQAAAA==eF5jYEAGH+wZUIEDABVvAXA=\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          AQAAAACAAABgAAAAGQAAAA==eF5jYMAHftjjlWb4glM+FAyu2gMAhbQFfQ==\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAACAAAAAAAAA\n        </DataArray>\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          AQAAAACAAABgAAAAHwAAAA==eF5jYIAAJijNyIAKYHxmND5MPUwcBmB8mDwAA2gAEw==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x2212\x22>\n          AQAAAACAAAAgAAAAEwAAAA==eF5jZoAANijNCaV5oDQAAgAAHw==\n        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n"),
    ("binary_zlib_u64_f32_be.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x221.0\x22 byte_order=\x22BigEndian\x22 header_type=\x22UInt64\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22 NumberOfVerts=\x220\x22 NumberOfLines=\x220\x22 NumberOfStrips=\x220\x22 NumberOfPolys=\x224\x22>\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x223\x22>\n          AAAAAAAAAAEAAAAAAACAAAAAAAAAAAAgAAAAAAAAAA8=eF5z4GAAAwccNAAWgAEh\n        </DataArray>\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x222\x22>\n          AAAAAAAAAAEAAAAAAACAAAAAAAAAAAAgAAAAAAAAABM=eF5jYIAA+w8MKMABSgMAHZgBcA==\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float32\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          AAAAAAAAAAEAAAAAAACAAAAAAAAAAAAwAAAAAAAAABg=eF5jYEAA+wMMKMB+ASrfbtWq1QA5DQQc\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x221e+299\x22 RangeMax=\x22-1e+299\x22>\n          AAAAAAAAAAAAAAAAAACAAAAAAAAAAAAA\n        </DataArray>\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          AAAAAAAAAAEAAAAAAACAAAAAAAAAAABgAAAAAAAAAB4=eF5jYEABTFCaEVUYzmdG48PUw8RhAMZnAgAC6gAT\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x223\x22 RangeMax=\x2212\x22>\n          AAAAAAAAAAEAAAAAAACAAAAAAAAAAAAgAAAAAAAAABU=eF5jYAADZgjFwAalOaE0DwABLgAf\n        </DataArray>\n      </Polys>\n    </Piece>\n  </PolyData>\n</VTKFile>\n"),
    ("appended_raw_none_u64.vtp", b"<VTKFile type=\x22PolyData\x22 version=\x221.0\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt64\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2240\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2280\x22                  />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22184\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22192\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22200\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22208\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22216\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22224\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22232\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22336\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22raw\x22>\n   _ \x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x08@\x00\x00\x00\x00\x00\x00\x08@\x00\x00\x00\x00\x00\x00\x08@\x00\x00\x00\x00\x00\x00\x08@ \x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xf0?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00@`\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xf8?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xf4?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00UUUUUU\xd5?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00`\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x02\x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00\x02\x00\x00\x00\x00\x00\x00\x00 \x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00\x06\x00\x00\x00\x00\x00\x00\x00\x09\x00\x00\x00\x00\x00\x00\x00\x0c\x00\x00\x00\x00\x00\x00\x00\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_raw_zlib_u32_f32.vtp", b"<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2232\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float32\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2265\x22                  />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22105\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22117\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22129\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22141\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22153\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22165\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22177\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22224\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22raw\x22>\n   _\x01\x00\x00\x00\x00\x80\x00\x00 \x00\x00\x00\x10\x00\x00\x00x^c`\x00\x01\x0e\x07\x06\x1c4\x00\x0e\xe0\x01!\x01\x00\x00\x00\x00\x80\x00\x00 \x00\x00\x00\x11\x00\x00\x00x^c`@\x06\x1f\xec\x19P\x81\x03\x00\x15o\x01p\x01\x00\x00\x00\x00\x80\x00\x000\x00\x00\x00\x18\x00\x00\x00x^c`@\x06\x07\xecQ\xb8\x0c\x0bP\xf8\xabW\xad\xb2\x03\x007z\x04\x1c\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x80\x00\x00`\x00\x00\x00\x1f\x00\x00\x00x^c`\x80\x00&(\xcd\xc8\x80\n`|f4>L=L\x1c\x06`|\x98<\x00\x03h\x00\x13\x01\x00\x00\x00\x00\x80\x00\x00 \x00\x00\x00\x13\x00\x00\x00x^cf\x80\x006(\xcd\x09\xa5y\xa04\x00\x02\x00\x00\x1f\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_b64_none_u32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2248\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2296\x22                  />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22232\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22240\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22248\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22256\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22264\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22272\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22280\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22416\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22base64\x22>\n   _IAAAAAAAAAAAAAhAAAAAAAAACEAAAAAAAAAIQAAAAAAAAAhAIAAAAAAAAAAAAAAAAAAAAAAA8D8AAAAAAAAAAAAAAAAAAABAYAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPg/AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA9D8AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABVVVVVVVXVPw==AAAAAA==AAAAAA==AAAAAA==AAAAAA==AAAAAA==AAAAAA==YAAAAAAAAAAAAAAAAgAAAAAAAAABAAAAAAAAAAAAAAAAAAAAAQAAAAAAAAADAAAAAAAAAAEAAAAAAAAAAgAAAAAAAAADAAAAAAAAAAAAAAAAAAAAAwAAAAAAAAACAAAAAAAAAA==IAAAAAMAAAAAAAAABgAAAAAAAAAJAAAAAAAAAAwAAAAAAAAA\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_b64_none_u64_f32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x221.0\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt64\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2256\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float32\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x22112\x22                 />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22188\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22200\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22212\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22224\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22236\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22248\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22260\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22400\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22base64\x22>\n   _IAAAAAAAAAAAAAAAAAAIQAAAAAAAAAhAAAAAAAAACEAAAAAAAAAIQA==IAAAAAAAAAAAAAAAAAAAAAAAAAAAAPA/AAAAAAAAAAAAAAAAAAAAQA==MAAAAAAAAAAAAAAAAAAAAAAAAAAAAMA/AAAAAAAAAAAAAAAAAACgPwAAAAAAAAAAAAAAAKuqqj4=AAAAAAAAAAA=AAAAAAAAAAA=AAAAAAAAAAA=AAAAAAAAAAA=AAAAAAAAAAA=AAAAAAAAAAA=YAAAAAAAAAAAAAAAAAAAAAIAAAAAAAAAAQAAAAAAAAAAAAAAAAAAAAEAAAAAAAAAAwAAAAAAAAABAAAAAAAAAAIAAAAAAAAAAwAAAAAAAAAAAAAAAAAAAAMAAAAAAAAAAgAAAAAAAAA=IAAAAAAAAAADAAAAAAAAAAYAAAAAAAAACQAAAAAAAAAMAAAAAAAAAA==\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_b64_zlib_u32.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2248\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2296\x22                  />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22156\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22172\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22188\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22204\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22220\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22236\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22252\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22320\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22base64\x22>\n   _AQAAAACAAAAgAAAAEAAAAA==eF5jYAABDgcGHDQADuABIQ==AQAAAACAAAAgAAAAEQAAAA==eF5jYEAGH+wZUIEDABVvAXA=AQAAAACAAABgAAAAGQAAAA==eF5jYMAHftjjlWb4glM+FAyu2gMAhbQFfQ==AAAAAACAAAAAAAAAAAAAAACAAAAAAAAAAAAAAACAAAAAAAAAAAAAAACAAAAAAAAAAAAAAACAAAAAAAAAAAAAAACAAAAAAAAAAQAAAACAAABgAAAAHwAAAA==eF5jYIAAJijNyIAKYHxmND5MPUwcBmB8mDwAA2gAEw==AQAAAACAAAAgAAAAEwAAAA==eF5jZoAANijNCaV5oDQAAgAAHw==\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_b64_zlib_u64.vtp", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22PolyData\x22 version=\x221.0\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt64\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <PolyData>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfVerts=\x220\x22                    NumberOfLines=\x220\x22                    NumberOfStrips=\x220\x22                    NumberOfPolys=\x224\x22                   >\n      <PointData Scalars=\x22RegionId\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22RegionId\x22 format=\x22appended\x22 RangeMin=\x223\x22                    RangeMax=\x223\x22                    offset=\x220\x22                   />\n      </PointData>\n      <CellData Scalars=\x22Face_ID\x22>\n        <DataArray type=\x22Float64\x22 Name=\x22Face_ID\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x222\x22                    offset=\x2268\x22                  />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x22136\x22                 />\n      </Points>\n      <Verts>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22216\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22248\x22                 />\n      </Verts>\n      <Lines>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22280\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22312\x22                 />\n      </Lines>\n      <Strips>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22344\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22376\x22                 />\n      </Strips>\n      <Polys>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22408\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22496\x22                 />\n      </Polys>\n    </Piece>\n  </PolyData>\n  <AppendedData encoding=\x22base64\x22>\n   _AQAAAAAAAAAAgAAAAAAAACAAAAAAAAAAEAAAAAAAAAA=eF5jYAABDgcGHDQADuABIQ==AQAAAAAAAAAAgAAAAAAAACAAAAAAAAAAEQAAAAAAAAA=eF5jYEAGH+wZUIEDABVvAXA=AQAAAAAAAAAAgAAAAAAAAGAAAAAAAAAAGQAAAAAAAAA=eF5jYMAHftjjlWb4glM+FAyu2gMAhbQFfQ==AAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAgAAAAAAAAAAAAAAAAAAAAQAAAAAAAAAAgAAAAAAAAGAAAAAAAAAAHwAAAAAAAAA=eF5jYIAAJijNyIAKYHxmND5MPUwcBmB8mDwAA2gAEw==AQAAAAAAAAAAgAAAAAAAACAAAAAAAAAAEwAAAAAAAAA=eF5jZoAANijNCaV5oDQAAgAAHw==\n  </AppendedData>\n</VTKFile>\n"),
    ("ascii_none_u64.vtu", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22UnstructuredGrid\x22 version=\x221.0\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt64\x22>\n  <UnstructuredGrid>\n    <Piece NumberOfPoints=\x224\x22 NumberOfCells=\x221\x22>\n      <PointData>\n      </PointData>\n      <CellData Scalars=\x22ModelRegionID\x22>\n        <DataArray type=\x22Int32\x22 Name=\x22ModelRegionID\x22 format=\x22ascii\x22 RangeMin=\x222\x22 RangeMax=\x222\x22>\n          2\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22ascii\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          0 0 0 1.5 0 0\n          0 1.25 0 0 0 0.3333333333333333\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Cells>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22ascii\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          0 1 2 3\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22ascii\x22 RangeMin=\x224\x22 RangeMax=\x224\x22>\n          4\n        </DataArray>\n        <DataArray type=\x22UInt8\x22 Name=\x22types\x22 format=\x22ascii\x22 RangeMin=\x2210\x22 RangeMax=\x2210\x22>\n          10\n        </DataArray>\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n"),
    ("binary_zlib_u32.vtu", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22UnstructuredGrid\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <UnstructuredGrid>\n    <Piece NumberOfPoints=\x224\x22 NumberOfCells=\x221\x22>\n      <PointData>\n      </PointData>\n      <CellData Scalars=\x22ModelRegionID\x22>\n        <DataArray type=\x22Int32\x22 Name=\x22ModelRegionID\x22 format=\x22binary\x22 RangeMin=\x222\x22 RangeMax=\x222\x22>\n          AQAAAACAAAAEAAAADAAAAA==eF5jYmBgAAAADAAD\n        </DataArray>\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x221.5\x22>\n          AQAAAACAAABgAAAAGQAAAA==eF5jYMAHftjjlWb4glM+FAyu2gMAhbQFfQ==\n          <InformationKey name=\x22L2_NORM_RANGE\x22 location=\x22vtkDataArray\x22 length=\x222\x22>\n            <Value index=\x220\x22>\n              0\n            </Value>\n            <Value index=\x221\x22>\n              1.5\n            </Value>\n          </InformationKey>\n        </DataArray>\n      </Points>\n      <Cells>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22binary\x22 RangeMin=\x220\x22 RangeMax=\x223\x22>\n          AQAAAACAAAAgAAAAEwAAAA==eF5jYIAARijNBKWZoTQAAHAABw==\n        </DataArray>\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22binary\x22 RangeMin=\x224\x22 RangeMax=\x224\x22>\n          AQAAAACAAAAIAAAACwAAAA==eF5jYYAAAAAoAAU=\n        </DataArray>\n        <DataArray type=\x22UInt8\x22 Name=\x22types\x22 format=\x22binary\x22 RangeMin=\x2210\x22 RangeMax=\x2210\x22>\n          AQAAAACAAAABAAAACQAAAA==eF7jAgAACwAL\n        </DataArray>\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n"),
    ("appended_raw_none_u32.vtu", b"<VTKFile type=\x22UnstructuredGrid\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22>\n  <UnstructuredGrid>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfCells=\x221\x22                   >\n      <PointData>\n      </PointData>\n      <CellData Scalars=\x22ModelRegionID\x22>\n        <DataArray type=\x22Int32\x22 Name=\x22ModelRegionID\x22 format=\x22appended\x22 RangeMin=\x222\x22                    RangeMax=\x222\x22                    offset=\x220\x22                   />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x228\x22                   />\n      </Points>\n      <Cells>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22108\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22144\x22                 />\n        <DataArray type=\x22UInt8\x22 Name=\x22types\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22156\x22                 />\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n  <AppendedData encoding=\x22raw\x22>\n   _\x04\x00\x00\x00\x02\x00\x00\x00`\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xf8?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\xf4?\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00UUUUUU\xd5? \x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x02\x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00\x08\x00\x00\x00\x04\x00\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\n\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_raw_zlib_u64.vtu", b"<VTKFile type=\x22UnstructuredGrid\x22 version=\x221.0\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt64\x22 compressor=\x22vtkZLibDataCompressor\x22>\n  <UnstructuredGrid>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfCells=\x221\x22                   >\n      <PointData>\n      </PointData>\n      <CellData Scalars=\x22ModelRegionID\x22>\n        <DataArray type=\x22Int32\x22 Name=\x22ModelRegionID\x22 format=\x22appended\x22 RangeMin=\x222\x22                    RangeMax=\x222\x22                    offset=\x220\x22                   />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2244\x22                  />\n      </Points>\n      <Cells>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22101\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22152\x22                 />\n        <DataArray type=\x22UInt8\x22 Name=\x22types\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22195\x22                 />\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n  <AppendedData encoding=\x22raw\x22>\n   _\x01\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x04\x00\x00\x00\x00\x00\x00\x00\x0c\x00\x00\x00\x00\x00\x00\x00x^cb``\x00\x00\x00\x0c\x00\x03\x01\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00`\x00\x00\x00\x00\x00\x00\x00\x19\x00\x00\x00\x00\x00\x00\x00x^c`\xc0\x07~\xd8\xe3\x95f\xf8\x82S>\x14\x0c\xae\xda\x03\x00\x85\xb4\x05}\x01\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00 \x00\x00\x00\x00\x00\x00\x00\x13\x00\x00\x00\x00\x00\x00\x00x^c`\x80\x00F(\xcd\x04\xa5\x99\xa14\x00\x00p\x00\x07\x01\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x08\x00\x00\x00\x00\x00\x00\x00\x0b\x00\x00\x00\x00\x00\x00\x00x^ca\x80\x00\x00\x00(\x00\x05\x01\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00\x09\x00\x00\x00\x00\x00\x00\x00x^\xe3\x02\x00\x00\x0b\x00\x0b\n  </AppendedData>\n</VTKFile>\n"),
    ("appended_b64_none_u32.vtu", b"<?xml version=\x221.0\x22?>\n<VTKFile type=\x22UnstructuredGrid\x22 version=\x220.1\x22 byte_order=\x22LittleEndian\x22 header_type=\x22UInt32\x22>\n  <UnstructuredGrid>\n    <Piece NumberOfPoints=\x224\x22                    NumberOfCells=\x221\x22                   >\n      <PointData>\n      </PointData>\n      <CellData Scalars=\x22ModelRegionID\x22>\n        <DataArray type=\x22Int32\x22 Name=\x22ModelRegionID\x22 format=\x22appended\x22 RangeMin=\x222\x22                    RangeMax=\x222\x22                    offset=\x220\x22                   />\n      </CellData>\n      <Points>\n        <DataArray type=\x22Float64\x22 Name=\x22Points\x22 NumberOfComponents=\x223\x22 format=\x22appended\x22 RangeMin=\x220\x22                    RangeMax=\x221.5\x22                  offset=\x2212\x22                  />\n      </Points>\n      <Cells>\n        <DataArray type=\x22Int64\x22 Name=\x22connectivity\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22148\x22                 />\n        <DataArray type=\x22Int64\x22 Name=\x22offsets\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22196\x22                 />\n        <DataArray type=\x22UInt8\x22 Name=\x22types\x22 format=\x22appended\x22 RangeMin=\x22\x22                     RangeMax=\x22\x22                     offset=\x22212\x22                 />\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n  <AppendedData encoding=\x22base64\x22>\n   _BAAAAAIAAAA=YAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAPg/AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA9D8AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABVVVVVVVXVPw==IAAAAAAAAAAAAAAAAQAAAAAAAAACAAAAAAAAAAMAAAAAAAAACAAAAAQAAAAAAAAAAQAAAAo=\n  </AppendedData>\n</VTKFile>\n"),
];

#[test]
fn validate_refuses_coordinates_no_anatomy_has() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = sample_surface();
    m.vertices
        .iter_mut()
        .for_each(|v| *v = v.map(|x| x * 1e300));
    let path = dir.path().join("huge.vtp");
    chdmesh::mesh::io::write_vtp(&path, &m, &Default::default()).unwrap();
    let out = crate::util::chdmesh(&["validate", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("huge.vtp") && err.contains("not an anatomy"),
        "{err}"
    );
}
