//! The geometry commands as users call them: `chdmesh mesh` on the real
//! segmentation, `chdmesh validate` counts and gates, TetGen crashes turned
//! into errors, and bad surfaces rejected cleanly. Files for the pyvista and
//! pymeshlab cross-checks (tests/python/test_geometry.py) go to
//! target/geometry-samples/.

use crate::util::{self, chdmesh, real_arg, real_map, WH_MAP, WH_TEMPLATE};
use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::mesh::io;
use chdmesh::mesh::TriMesh;
use std::path::{Path, PathBuf};
use std::process::Output;

fn samples(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/geometry-samples")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.parent().unwrap()).unwrap();
    d
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn sphere(d: [f64; 3], label: u8) -> TriMesh {
    let (mut vertices, triangles) = util::icosphere(3);
    for p in &mut vertices {
        for a in 0..3 {
            p[a] += d[a];
        }
    }
    let labels = vec![label; triangles.len()];
    TriMesh {
        vertices,
        triangles,
        labels,
    }
}

/// Two 642-vertex unit icospheres, the second offset by (0.7, 0.1, 0.05), as one structure.
fn overlapping_spheres() -> TriMesh {
    TriMesh::merge(&[sphere([0.0; 3], 1), sphere([0.7, 0.1, 0.05], 1)])
}

#[test]
fn the_real_segmentation_meshes_into_valid_solver_files() {
    let Some(real) = real_arg(WH_MAP) else {
        return;
    };
    let out = samples("real");
    let o = chdmesh(&[
        "mesh",
        &real,
        "--labels",
        "mmwhs",
        "--out",
        out.to_str().unwrap(),
        "--volume",
        "per-structure",
        "--svmp",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let v = &report["validation"];
    assert_eq!(v["passed"], true);
    let structures = v["structures"].as_array().unwrap();
    assert_eq!(structures.len(), 7);
    for s in structures {
        let name = s["name"].as_str().unwrap();
        for key in [
            "closed",
            "edge_manifold",
            "consistently_oriented",
            "outward",
        ] {
            assert_eq!(s[key], true, "{name}: {key}");
        }
        assert_eq!(s["intersecting_pairs"], 0, "{name}");
        assert_eq!(s["euler_characteristic"], 2, "{name}");
        let q = &s["tetrahedralization"]["quality"];
        assert_eq!(q["non_positive_volumes"], 0, "{name}");
        assert!(
            q["scaled_jacobian"]["min"].as_f64().unwrap() > 0.0,
            "{name}"
        );
    }
    // Surfaces lie in the label map's mm space: bounding boxes within one voxel of the voxels'.
    let map = real_map().unwrap();
    let spacing = map.spacing();
    let tol = spacing.iter().cloned().fold(0.0, f64::max);
    for s in Structure::ALL {
        let (lo, hi) = voxel_box(map, s);
        let surface = io::read_surface(
            &out.join(format!("{}.vtp", s.name())),
            LabelConvention::ImageChd,
        )
        .unwrap();
        let (slo, shi) = mesh_box(&surface);
        for a in 0..3 {
            assert!(
                (slo[a] - lo[a]).abs() <= tol && (shi[a] - hi[a]).abs() <= tol,
                "{s} axis {a}: surface [{:.2}, {:.2}] vs voxels [{:.2}, {:.2}]",
                slo[a],
                shi[a],
                lo[a],
                hi[a]
            );
        }
        // Volume close to the voxel count's (smoothing and remeshing move it a little).
        let mask = map.count(s) as f64 * map.voxel_volume();
        assert!(
            (surface.signed_volume() / mask - 1.0).abs() < 0.01,
            "{s}: {} vs {mask}",
            surface.signed_volume()
        );
    }
    for f in [
        "surfaces.vtp",
        "volume.vtu",
        "svmp/LV/mesh-complete.mesh.vtu",
        "svmp/LV/mesh-complete.exterior.vtp",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

/// World box of a structure's voxels, each voxel taken as the cube around its centre.
fn voxel_box(map: &chdmesh::labelmap::LabelMap, s: Structure) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let [nx, ny, _] = map.dims;
    for (v, &l) in map.data.iter().enumerate() {
        if l != s.label() {
            continue;
        }
        let ijk = [
            (v % nx) as f64,
            ((v / nx) % ny) as f64,
            (v / (nx * ny)) as f64,
        ];
        for corner in [-0.5, 0.5] {
            let w = map.world([ijk[0] + corner, ijk[1] + corner, ijk[2] + corner]);
            for a in 0..3 {
                lo[a] = lo[a].min(w[a]);
                hi[a] = hi[a].max(w[a]);
            }
        }
    }
    (lo, hi)
}

fn mesh_box(m: &TriMesh) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &m.vertices {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

#[test]
fn validate_counts_the_pairs_of_two_overlapping_spheres_with_both_engines() {
    let dir = samples("spheres");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("two_spheres.vtp");
    io::write_vtp(&f, &overlapping_spheres(), &Default::default()).unwrap();
    for engine in ["cgal", "tetgen"] {
        let o = chdmesh(&[
            "validate",
            f.to_str().unwrap(),
            "--json",
            "--engine",
            engine,
        ]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v[0]["structures"][0]["intersecting_pairs"], 176, "{engine}");
        assert_eq!(v[0]["passed"], false);
    }
    // Apart, the same spheres pass, and between-structure pairs are counted separately.
    let two = TriMesh::merge(&[sphere([0.0; 3], 1), sphere([0.7, 0.1, 0.05], 2)]);
    let g = dir.join("two_structures.vtp");
    io::write_vtp(&g, &two, &Default::default()).unwrap();
    let o = chdmesh(&["validate", g.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["between"][0]["intersecting_pairs"], 176);
    let o = chdmesh(&[
        "validate",
        g.to_str().unwrap(),
        "--max-intersections-between",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("FAILED LV-RV: intersections between <= 0"),
        "{}",
        text(&o)
    );
}

#[test]
fn a_tetgen_crash_is_an_error_and_a_failed_gate_not_a_dead_process() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("crossing.stl");
    io::write_stl(&f, &overlapping_spheres()).unwrap();
    let o = chdmesh(&["validate", f.to_str().unwrap(), "--tetrahedralize"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("tetrahedralisation failed") && t.contains("tetgen"),
        "{t}"
    );
    assert!(!t.contains("panicked"), "{t}");
}

#[test]
fn the_real_surface_passes_validate_with_tetrahedra() {
    let Some(template) = real_arg(WH_TEMPLATE) else {
        return;
    };
    let o = chdmesh(&[
        "validate",
        &template,
        "--labels",
        "mmwhs",
        "--tetrahedralize",
        "--min-scaled-jacobian",
        "0.01",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let between: u64 = v[0]["between"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["intersecting_pairs"].as_u64().unwrap())
        .sum();
    assert_eq!(between, 5124, "FACTS.md: 5,124 pairs between regions");
    for s in v[0]["structures"].as_array().unwrap() {
        assert_eq!(s["intersecting_pairs"], 0);
        assert_eq!(
            s["tetrahedralization"]["quality"]["non_positive_volumes"],
            0
        );
    }
}

#[test]
fn bad_surfaces_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = sphere([0.0; 3], 1);
    let p = |n: &str| d.join(n);
    std::fs::write(p("empty.vtp"), b"").unwrap();
    io::write_vtp(&p("full.vtp"), &good, &Default::default()).unwrap();
    let bytes = std::fs::read(p("full.vtp")).unwrap();
    std::fs::write(p("truncated.vtp"), &bytes[..bytes.len() / 2]).unwrap();
    let mut nan = good.clone();
    nan.vertices[3][1] = f64::NAN;
    io::write_stl(&p("nan.stl"), &nan).unwrap();
    std::fs::write(
        p("none.stl"),
        [vec![0u8; 80], 0u32.to_le_bytes().to_vec()].concat(),
    )
    .unwrap();
    for (f, needles) in [
        ("empty.vtp", vec!["empty.vtp", "empty"]),
        ("truncated.vtp", vec!["truncated.vtp"]),
        ("nan.stl", vec!["nan.stl", "NaN"]),
        ("none.stl", vec!["none.stl"]),
    ] {
        let o = chdmesh(&["validate", p(f).to_str().unwrap()]);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(1), "{f}: {t}");
        assert!(!t.contains("panicked"), "{f}: {t}");
        for n in needles {
            assert!(t.contains(n), "{f}: no {n:?} in {t}");
        }
    }
    // Geometric defects are gate failures with the reason, not crashes.
    let mut hole = good.clone();
    hole.triangles.pop();
    hole.labels.pop();
    io::write_vtp(&p("hole.vtp"), &hole, &Default::default()).unwrap();
    let mut fin = good.clone();
    let [a, b, _] = fin.triangles[0];
    fin.vertices.push([0.0, 0.0, 3.0]);
    fin.triangles.push([a, b, (fin.vertices.len() - 1) as u32]);
    fin.labels.push(1);
    io::write_vtp(&p("fin.vtp"), &fin, &Default::default()).unwrap();
    for f in ["hole.vtp", "fin.vtp"] {
        let o = chdmesh(&["validate", p(f).to_str().unwrap()]);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(2), "{f}: {t}");
        assert!(
            t.contains("FAILED LV: closed, manifold, oriented"),
            "{f}: {t}"
        );
        assert!(!t.contains("panicked"), "{f}: {t}");
    }
}
