//! CGAL bridge: self-intersection counts on overlapping icospheres (the
//! 176 pairs CGAL, TetGen and pymeshlab agree on), intersections between
//! two separate surfaces, isotropic remeshing of a marching-tetrahedra
//! sphere and of the real LV (closed, manifold, outward, no
//! self-intersections, volume kept within 1 %), components, and input
//! validation.
use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::ffi::cgal;
use chdmesh::labelmap::nifti::read_label_map;
use chdmesh::mesh::{extract_level_set, extract_structure, TriMesh};
use chdmesh::Error;
use nalgebra::Matrix4;
use std::f64::consts::PI;
use std::time::Instant;

use crate::util::{self, real_data, V, WH_MAP};

/// Unit icosphere (3 subdivisions -> 642 vertices), labelled `label`.
fn icosphere(subdivisions: u32, label: u8) -> TriMesh {
    let (vertices, triangles) = util::icosphere(subdivisions);
    let labels = vec![label; triangles.len()];
    TriMesh {
        vertices,
        triangles,
        labels,
    }
}

fn shifted(m: &TriMesh, d: V) -> TriMesh {
    let mut out = m.clone();
    for p in &mut out.vertices {
        for ax in 0..3 {
            p[ax] += d[ax];
        }
    }
    out
}

const SHIFT: V = [0.7, 0.1, 0.05];

/// Mean edge length of a closed oriented manifold (each edge is traversed
/// once from its smaller to its larger vertex).
fn mean_edge_length(m: &TriMesh) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for t in &m.triangles {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if a < b {
                let (p, q) = (m.vertices[a as usize], m.vertices[b as usize]);
                sum +=
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                n += 1;
            }
        }
    }
    sum / n as f64
}

// ---------------------------------------------------------------------------
// Self-intersections

#[test]
fn a_single_icosphere_has_no_self_intersections() {
    let s = icosphere(3, 1);
    assert_eq!(s.vertices.len(), 642);
    assert_eq!(cgal::self_intersections(&s).unwrap(), vec![]);
    assert!(!cgal::does_self_intersect(&s).unwrap());
    assert_eq!(cgal::is_closed_manifold(&s).unwrap(), (true, true));
}

#[test]
fn overlapping_icospheres_give_176_pairs() {
    let a = icosphere(3, 1);
    let b = shifted(&a, SHIFT);
    let both = TriMesh::merge(&[a.clone(), b.clone()]);
    let t0 = Instant::now();
    let pairs = cgal::self_intersections(&both).unwrap();
    let t_self = t0.elapsed();
    let t0 = Instant::now();
    assert!(cgal::does_self_intersect(&both).unwrap());
    let t_does = t0.elapsed();
    let t0 = Instant::now();
    let between = cgal::intersecting_pairs_between(&a, &b).unwrap();
    let t_between = t0.elapsed();
    eprintln!(
        "two 642-vertex icospheres, shift {SHIFT:?}: self_intersections {} pairs in {t_self:?}, \
         does_self_intersect in {t_does:?}, intersecting_pairs_between {} pairs in {t_between:?}",
        pairs.len(),
        between.len()
    );
    assert_eq!(pairs.len(), 176);
    assert!(pairs.windows(2).all(|w| w[0] < w[1]), "not sorted/distinct");
    let nf = a.triangles.len() as u32;
    assert!(pairs.iter().all(|&(x, y)| x < nf && y >= nf));
    assert_eq!(between.len(), 176);
    assert!(between.windows(2).all(|w| w[0] < w[1]));
    // The same pairs, the second sphere's faces re-indexed.
    let from_self: Vec<(u32, u32)> = pairs.iter().map(|&(x, y)| (x, y - nf)).collect();
    assert_eq!(from_self, between);
}

// ---------------------------------------------------------------------------
// Remeshing

fn affine(spacing: f64, origin: f64) -> Matrix4<f64> {
    let mut a = Matrix4::identity();
    for ax in 0..3 {
        a[(ax, ax)] = spacing;
        a[(ax, 3)] = origin;
    }
    a
}

/// The marching-tetrahedra surface of a sphere of radius `r` mm from its
/// SDF on a 1 mm grid, faces labelled 3.
fn sdf_sphere(r: f64) -> TriMesh {
    let n = (2.0 * r) as usize + 11;
    let o = -((n - 1) as f64) / 2.0;
    let mut values = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = [o + i as f64, o + j as f64, o + k as f64];
                values.push(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r) as f32);
            }
        }
    }
    let mut m = extract_level_set(&values, [n; 3], &affine(1.0, o), 0.0, false).unwrap();
    m.labels.fill(3);
    m
}

/// Asserts closed, manifold, outward, no self-intersections, one label;
/// returns the volume change (relative).
fn check_remeshed(
    name: &str,
    input: &TriMesh,
    out: &TriMesh,
    target: f64,
    t: std::time::Duration,
) -> f64 {
    let (closed, manifold) = cgal::is_closed_manifold(out).unwrap();
    assert!(
        closed && manifold,
        "{name}: closed {closed}, manifold {manifold}"
    );
    assert!(out.is_closed() && out.edge_manifold() && out.consistently_oriented());
    assert!(out.is_outward(), "{name}: not outward");
    let t0 = Instant::now();
    let si = cgal::self_intersections(out).unwrap();
    let t_si = t0.elapsed();
    assert_eq!(si, vec![], "{name}: remeshed surface self-intersects");
    assert_eq!(out.labels.len(), out.triangles.len());
    assert_eq!(out.label_set(), input.label_set());
    let (v0, v1) = (input.signed_volume(), out.signed_volume());
    let dv = (v1 - v0) / v0;
    let mean = mean_edge_length(out);
    eprintln!(
        "{name}: {} -> {} vertices, {} -> {} faces, remesh to {target} mm in {t:?} \
         (self_intersections check {t_si:?}); mean edge {mean:.3} mm; volume {:.1} -> {:.1} mm^3 ({:+.3} %)",
        input.vertices.len(),
        out.vertices.len(),
        input.triangles.len(),
        out.triangles.len(),
        v0,
        v1,
        100.0 * dv
    );
    assert!(
        (mean - target).abs() <= 0.15 * target,
        "{name}: mean edge {mean} mm for target {target} mm"
    );
    dv
}

#[test]
fn remeshing_a_marching_sphere_keeps_it_closed_and_its_volume() {
    let r = 20.0;
    let s = sdf_sphere(r);
    assert!(s.is_closed() && s.is_outward());
    let t0 = Instant::now();
    let out = cgal::isotropic_remesh(&s, 1.5, 3, false).unwrap();
    let t = t0.elapsed();
    let dv = check_remeshed("SDF sphere r 20 mm", &s, &out, 1.5, t);
    assert!(dv.abs() < 0.01, "volume change {dv}");
    let exact = 4.0 / 3.0 * PI * r * r * r;
    eprintln!(
        "  analytic volume {exact:.1} mm^3: marching {:+.3} %, remeshed {:+.3} %",
        100.0 * (s.signed_volume() / exact - 1.0),
        100.0 * (out.signed_volume() / exact - 1.0)
    );
}

#[test]
fn remeshing_the_real_lv_keeps_it_closed_and_its_volume() {
    let Some(path) = real_data(WH_MAP) else {
        return;
    };
    let t0 = Instant::now();
    let map = read_label_map(&path, LabelConvention::Mmwhs).unwrap();
    let lv = extract_structure(&map, Structure::LV);
    eprintln!("real LV: read + extract in {:?}", t0.elapsed());
    let v0 = lv.signed_volume();
    assert!(
        (v0 / 48_976.0 - 1.0).abs() < 0.01,
        "marching LV volume {v0} mm^3"
    );
    let t0 = Instant::now();
    let out = cgal::isotropic_remesh(&lv, 1.5, 3, false).unwrap();
    let t = t0.elapsed();
    check_remeshed("real LV", &lv, &out, 1.5, t);
    let v1 = out.signed_volume();
    eprintln!(
        "  vs 48.976 mL: remeshed {:+.3} %",
        100.0 * (v1 / 48_976.0 - 1.0)
    );
    assert!(
        (v1 / 48_976.0 - 1.0).abs() < 0.01,
        "remeshed LV volume {v1} mm^3"
    );
}

// ---------------------------------------------------------------------------
// Components and checks

#[test]
fn keep_largest_component_keeps_the_bigger_sphere_exactly() {
    let big = icosphere(3, 5);
    let small = shifted(&icosphere(1, 2), [5.0, 0.0, 0.0]);
    let both = TriMesh::merge(&[small, big.clone()]);
    let out = cgal::keep_largest_component(&both).unwrap();
    assert_eq!(out.triangles.len(), big.triangles.len());
    assert!(
        out.vertices == big.vertices,
        "vertices differ (order or values)"
    );
    assert!(out.triangles == big.triangles, "triangles differ");
    assert!(out.labels == big.labels, "labels differ");
}

#[test]
fn open_and_non_manifold_surfaces_are_detected() {
    let mut open = icosphere(2, 1);
    open.triangles.pop();
    open.labels.pop();
    assert_eq!(cgal::is_closed_manifold(&open).unwrap(), (false, true));
    // A flipped face: still closed, no longer a consistently oriented mesh.
    let mut flipped = icosphere(2, 1);
    flipped.triangles[0].swap(1, 2);
    assert_eq!(cgal::is_closed_manifold(&flipped).unwrap(), (true, false));
    let e = cgal::self_intersections(&flipped).unwrap_err();
    assert!(e.to_string().contains("not a valid polygon mesh"), "{e}");
    // Remeshing an open surface protects its border and keeps it open.
    let out = cgal::isotropic_remesh(&open, 0.2, 2, true).unwrap();
    assert_eq!(cgal::is_closed_manifold(&out).unwrap(), (false, true));
}

// ---------------------------------------------------------------------------
// Bad input

#[test]
fn bad_input_is_rejected_with_its_cause() {
    let msg = |r: Result<_, Error>| match r {
        Err(e @ Error::Invalid(_)) => e.to_string(),
        Err(e) => panic!("wrong error kind: {e}"),
        Ok(()) => panic!("bad input accepted"),
    };
    let mut nan = icosphere(1, 1);
    nan.vertices[7][1] = f64::NAN;
    let e = msg(cgal::self_intersections(&nan).map(drop));
    assert!(e.contains("vertex 7") && e.contains("NaN"), "{e}");

    let mut range = icosphere(1, 1);
    range.triangles[3][2] = 1000;
    let e = msg(cgal::isotropic_remesh(&range, 1.0, 1, false).map(drop));
    assert!(
        e.contains("triangle 3") && e.contains("out of range"),
        "{e}"
    );

    let empty = TriMesh::default();
    let e = msg(cgal::does_self_intersect(&empty).map(drop));
    assert!(e.contains("zero triangles"), "{e}");
    let e = msg(cgal::intersecting_pairs_between(&icosphere(1, 1), &empty).map(drop));
    assert!(e.contains("zero triangles") && e.contains("second"), "{e}");

    let mut rep = icosphere(1, 1);
    rep.triangles[0][1] = rep.triangles[0][0];
    let e = msg(cgal::is_closed_manifold(&rep).map(drop));
    assert!(e.contains("repeats a vertex"), "{e}");

    let two = TriMesh::merge(&[icosphere(1, 1), shifted(&icosphere(1, 2), [3.0, 0.0, 0.0])]);
    let e = msg(cgal::isotropic_remesh(&two, 1.0, 1, false).map(drop));
    assert!(e.contains("one structure at a time"), "{e}");

    let e = msg(cgal::isotropic_remesh(&icosphere(1, 1), 0.0, 1, false).map(drop));
    assert!(e.contains("target edge"), "{e}");
}

// ---------------------------------------------------------------------------
// Repair (experimental in CGAL)

#[test]
fn remove_self_intersections_repairs_a_dented_sphere() {
    // One vertex of a 642-vertex sphere pushed through to the far side: its
    // fan of faces crosses the opposite wall.
    let mut s = icosphere(3, 4);
    let before_pairs = {
        let p = s.vertices[0];
        s.vertices[0] = [-1.3 * p[0], -1.3 * p[1], -1.3 * p[2]];
        cgal::self_intersections(&s).unwrap().len()
    };
    assert!(before_pairs > 0);
    let t0 = Instant::now();
    let r = cgal::remove_self_intersections(&s);
    let t = t0.elapsed();
    match r {
        Ok(out) => {
            let after = cgal::self_intersections(&out).unwrap().len();
            eprintln!(
                "remove_self_intersections: {before_pairs} -> {after} pairs, {} -> {} vertices in {t:?}",
                s.vertices.len(),
                out.vertices.len()
            );
            assert_eq!(after, 0);
            assert_eq!(cgal::is_closed_manifold(&out).unwrap(), (true, true));
            assert_eq!(out.label_set(), vec![4]);
        }
        Err(e) => {
            eprintln!("remove_self_intersections: {before_pairs} pairs, gave up in {t:?}: {e}");
            assert!(e.to_string().contains("could not remove"), "{e}");
        }
    }
}

/// Remeshing runs in a forked child: coordinates so far out that the
/// sphere's vertices collapse onto a few doubles (a 1e20 mm offset, the
/// segfault a corrupt sform once caused inside `tangential_relaxation`)
/// crash CGAL 5.5 in the child, and this process gets the signal as an error.
#[test]
fn remeshing_collapsed_geometry_cannot_take_the_process_down() {
    let far = shifted(&icosphere(2, 1), [1e20, 1e20, 1e20]);
    let e = cgal::isotropic_remesh(&far, 0.5, 3, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("isotropic_remeshing crashed (signal 11"), "{e}");
    // The bridge still works afterwards, in the same process.
    let ok = cgal::isotropic_remesh(&icosphere(2, 1), 0.3, 3, false).unwrap();
    assert!(ok.is_closed() && !ok.triangles.is_empty());
}
