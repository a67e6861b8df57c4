//! Surface meshes: invariant checks on hand-made meshes, marching-tetrahedra
//! extraction of analytic level sets (sphere on isotropic, anisotropic and
//! reflected grids; torus; two spheres), Taubin smoothing, and the real map.

use std::f64::consts::PI;
use std::time::Instant;

use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::labelmap::{nifti, LabelMap};
use chdmesh::mesh::{
    extract_level_set, extract_occupancy, extract_structure, keep_largest_component, taubin_smooth,
    TetMesh, TopologyReport, TriMesh,
};
use nalgebra::{Matrix4, Vector4};

use crate::util::{real_data, WH_MAP};

// ---------------------------------------------------------------------------
// Helpers

/// An axis-aligned affine with the given spacings (negative = reflected axis)
/// and origin.
fn affine(spacing: [f64; 3], origin: [f64; 3]) -> Matrix4<f64> {
    let mut a = Matrix4::identity();
    for ax in 0..3 {
        a[(ax, ax)] = spacing[ax];
        a[(ax, 3)] = origin[ax];
    }
    a
}

/// Samples `f(world point)` on a grid.
fn sample(dims: [usize; 3], a: &Matrix4<f64>, f: impl Fn([f64; 3]) -> f64) -> Vec<f32> {
    let mut v = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let w = a * Vector4::new(i as f64, j as f64, k as f64, 1.0);
                v.push(f([w[0], w[1], w[2]]) as f32);
            }
        }
    }
    v
}

fn dist(p: [f64; 3], c: [f64; 3]) -> f64 {
    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
}

/// Signed distance, positive inside a sphere.
fn sphere(c: [f64; 3], r: f64) -> impl Fn([f64; 3]) -> f64 {
    move |p| r - dist(p, c)
}

/// Closed, edge-manifold, consistently oriented, outward, no duplicates.
#[track_caller]
fn assert_watertight(r: &TopologyReport) {
    assert!(r.triangles > 0, "{r:?}");
    assert!(r.closed && r.boundary_edges == 0, "{r:?}");
    assert!(r.edge_manifold && r.non_manifold_edges == 0, "{r:?}");
    assert!(r.consistently_oriented, "{r:?}");
    assert!(r.outward && r.signed_volume_mm3 > 0.0, "{r:?}");
    assert_eq!(r.duplicate_vertices, 0, "{r:?}");
    assert_eq!(r.degenerate_triangles, 0, "{r:?}");
    // Closed 2-manifold: 3F = 2E.
    assert_eq!(3 * r.triangles, 2 * r.edges, "{r:?}");
}

#[track_caller]
fn assert_rel(got: f64, want: f64, tol: f64, what: &str) {
    let rel = (got - want).abs() / want.abs();
    assert!(
        rel <= tol,
        "{what}: got {got}, want {want} (relative error {rel:.4} > {tol})"
    );
}

/// The unit cube as 12 outward triangles on 8 shared vertices.
fn cube() -> TriMesh {
    let vertices = (0..8)
        .map(|c| [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64])
        .collect();
    let triangles = vec![
        [0, 2, 3],
        [0, 3, 1], // z = 0, normal -z
        [4, 5, 7],
        [4, 7, 6], // z = 1, +z
        [0, 1, 5],
        [0, 5, 4], // y = 0, -y
        [2, 6, 7],
        [2, 7, 3], // y = 1, +y
        [0, 4, 6],
        [0, 6, 2], // x = 0, -x
        [1, 3, 7],
        [1, 7, 5], // x = 1, +x
    ];
    TriMesh {
        vertices,
        triangles,
        labels: vec![1; 12],
    }
}

// ---------------------------------------------------------------------------
// Invariant checks on hand-made meshes

#[test]
fn unit_cube_checks() {
    let m = cube();
    let r = m.report();
    assert_watertight(&r);
    assert_eq!(r.euler_characteristic, 2);
    assert_eq!(r.components, 1);
    assert!((r.signed_volume_mm3 - 1.0).abs() < 1e-12);
    assert!((r.surface_area_mm2 - 6.0).abs() < 1e-12);
    // JSON report carries every field.
    let json = serde_json::to_string(&r).unwrap();
    assert!(json.contains("\"euler_characteristic\":2"), "{json}");
}

#[test]
fn broken_meshes_are_detected() {
    // One face removed: open.
    let mut open = cube();
    open.triangles.pop();
    open.labels.pop();
    let r = open.report();
    assert!(!r.closed && r.boundary_edges == 3, "{r:?}");
    assert!(r.edge_manifold && r.consistently_oriented);

    // One face flipped: closed but inconsistently oriented.
    let mut flipped = cube();
    flipped.triangles[0].swap(1, 2);
    assert!(flipped.is_closed() && !flipped.consistently_oriented());

    // All faces flipped: consistent but inward.
    let mut inward = cube();
    inward.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    assert!(inward.consistently_oriented() && !inward.is_outward());
    assert!((inward.signed_volume() + 1.0).abs() < 1e-12);

    // A fin on an edge: three faces share edge 0-2.
    let mut fin = cube();
    fin.vertices.push([-1.0, 0.5, 0.5]);
    fin.triangles.push([0, 2, 8]);
    fin.labels.push(1);
    assert!(!fin.edge_manifold());
}

#[test]
fn merge_submesh_components_and_duplicates() {
    let a = cube();
    let mut b = cube();
    b.vertices.iter_mut().for_each(|v| v[0] += 3.0);
    b.labels.fill(2);
    let m = TriMesh::merge(&[a.clone(), b]);
    assert_eq!(m.vertices.len(), 16);
    let (ids, n) = m.connected_components();
    assert_eq!(n, 2);
    assert!(ids[..12].iter().all(|&c| c == 0) && ids[12..].iter().all(|&c| c == 1));
    assert_eq!(m.euler_characteristic(), 4);
    assert!((m.signed_volume() - 2.0).abs() < 1e-12);
    let sub = m.submesh(2);
    assert_eq!((sub.vertices.len(), sub.triangles.len()), (8, 12));
    assert!(sub.vertices.iter().all(|v| v[0] >= 3.0));
    assert_eq!(m.label_set(), vec![1, 2]);

    // A triangle soup (each face its own three vertices) welds back to the cube.
    let mut soup = TriMesh::default();
    for t in &a.triangles {
        let base = soup.vertices.len() as u32;
        soup.vertices
            .extend(t.iter().map(|&i| a.vertices[i as usize]));
        soup.triangles.push([base, base + 1, base + 2]);
        soup.labels.push(1);
    }
    assert!(!soup.is_closed());
    assert_eq!(soup.report().duplicate_vertices, 36 - 8);
    assert_eq!(soup.remove_duplicate_vertices(), 36 - 8);
    let r = soup.report();
    assert_watertight(&r);
    assert_eq!((r.vertices, r.euler_characteristic), (8, 2));
}

#[test]
fn tet_signed_volumes_follow_vtk_order() {
    let t = TetMesh {
        vertices: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ],
        tets: vec![[0, 1, 2, 3], [0, 2, 1, 3]],
        regions: vec![1, 1],
    };
    let v = t.signed_volumes();
    assert!(
        (v[0] - 1.0 / 6.0).abs() < 1e-15 && (v[1] + 1.0 / 6.0).abs() < 1e-15,
        "{v:?}"
    );
}

// ---------------------------------------------------------------------------
// Extraction of analytic level sets

/// Sphere of radius 20 mm on a grid with `spacing`, centred in the grid.
fn sphere_case(spacing: [f64; 3]) -> (TriMesh, [f64; 3]) {
    let r = 20.0;
    let dims: [usize; 3] = std::array::from_fn(|ax| (50.0 / spacing[ax].abs()).ceil() as usize);
    // Origin chosen so the grid covers about [-25, 25] mm on every axis
    // (for a reflected axis the origin is the high end).
    let origin: [f64; 3] = std::array::from_fn(|ax| -spacing[ax] * (dims[ax] as f64 - 1.0) / 2.0);
    let a = affine(spacing, origin);
    let c = [0.3, -0.2, 0.1]; // off the grid points on purpose
    let values = sample(dims, &a, sphere(c, r));
    (extract_level_set(&values, dims, &a, 0.0, true).unwrap(), c)
}

#[track_caller]
fn check_sphere(m: &TriMesh, c: [f64; 3], r: f64) {
    let rep = m.report();
    assert_watertight(&rep);
    assert_eq!(rep.euler_characteristic, 2, "{rep:?}");
    assert_eq!(rep.components, 1);
    assert_rel(
        rep.signed_volume_mm3,
        4.0 / 3.0 * PI * r.powi(3),
        0.01,
        "sphere volume",
    );
    assert_rel(rep.surface_area_mm2, 4.0 * PI * r * r, 0.02, "sphere area");
    // Every vertex is interpolated on a grid edge, so it lies close to the sphere.
    let worst = m
        .vertices
        .iter()
        .map(|&v| (dist(v, c) - r).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.1, "vertex off the sphere by {worst} mm");
    println!(
        "sphere: {} vertices, {} faces, volume error {:+.4} %, area error {:+.4} %",
        rep.vertices,
        rep.triangles,
        100.0 * (rep.signed_volume_mm3 / (4.0 / 3.0 * PI * r.powi(3)) - 1.0),
        100.0 * (rep.surface_area_mm2 / (4.0 * PI * r * r) - 1.0)
    );
}

#[test]
fn sphere_isotropic_grid() {
    let (m, c) = sphere_case([1.0, 1.0, 1.0]);
    check_sphere(&m, c, 20.0);
    assert!(m.labels.iter().all(|&l| l == 0));
}

#[test]
fn sphere_anisotropic_grid() {
    let (m, c) = sphere_case([0.7, 1.0, 1.3]);
    check_sphere(&m, c, 20.0);
}

#[test]
fn sphere_reflected_grids_stay_outward() {
    // One reflected axis (negative determinant) and two (positive again).
    for spacing in [[-1.0, 1.0, 1.0], [-0.8, 1.0, -1.2]] {
        let (m, c) = sphere_case(spacing);
        check_sphere(&m, c, 20.0);
    }
}

#[test]
fn sphere_oblique_affine() {
    // A rotated, sheared grid: the affine carries everything to world mm.
    let (ca, sa) = (0.6f64.cos(), 0.6f64.sin());
    let mut a = Matrix4::new(
        0.9 * ca,
        -0.9 * sa,
        0.1,
        0.0,
        0.9 * sa,
        0.9 * ca,
        0.0,
        0.0,
        0.0,
        0.0,
        -1.1,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
    );
    let dims = [70, 70, 60];
    // Centre the grid on the world origin.
    let mid = a * Vector4::new(34.5, 34.5, 29.5, 1.0);
    for ax in 0..3 {
        a[(ax, 3)] = -mid[ax];
    }
    let c = [1.0, 2.0, -1.5];
    let values = sample(dims, &a, sphere(c, 20.0));
    let m = extract_level_set(&values, dims, &a, 0.0, true).unwrap();
    check_sphere(&m, c, 20.0);
}

#[test]
fn inside_below_and_level() {
    // Distance from the centre < 20: inside where the value is below the level.
    let a = affine([1.0; 3], [-25.0; 3]);
    let dims = [51; 3];
    let values = sample(dims, &a, |p| dist(p, [0.0; 3]));
    let m = extract_level_set(&values, dims, &a, 20.0, false).unwrap();
    check_sphere(&m, [0.0; 3], 20.0);
    // Wrong length is an error, not a panic.
    let e = extract_level_set(&values[1..], dims, &a, 20.0, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("51x51x51"), "{e}");
    // Nothing inside: empty mesh.
    assert!(extract_level_set(&values, dims, &a, -1.0, false)
        .unwrap()
        .triangles
        .is_empty());
}

#[test]
fn surface_cut_by_the_grid_border_is_closed() {
    // The whole grid is inside: the padding caps it into a closed box.
    let a = affine([1.0; 3], [0.0; 3]);
    let dims = [6, 5, 4];
    let m = extract_level_set(&vec![1.0; 120], dims, &a, 0.5, true).unwrap();
    let r = m.report();
    assert_watertight(&r);
    assert_eq!(r.euler_characteristic, 2);
}

#[test]
fn torus_has_euler_characteristic_zero() {
    let a = affine([1.0; 3], [-25.0, -25.0, -10.0]);
    let dims = [51, 51, 21];
    let (big, small) = (15.0, 6.0);
    let values = sample(dims, &a, |p| {
        let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - big;
        small - (q * q + p[2] * p[2]).sqrt()
    });
    let m = extract_level_set(&values, dims, &a, 0.0, true).unwrap();
    let r = m.report();
    assert_watertight(&r);
    assert_eq!(r.euler_characteristic, 0, "{r:?}");
    assert_eq!(r.components, 1);
    assert_rel(
        r.signed_volume_mm3,
        2.0 * PI * PI * big * small * small,
        0.02,
        "torus volume",
    );
}

#[test]
fn two_spheres_and_keep_largest_component() {
    let a = affine([1.0; 3], [-30.0, -15.0, -15.0]);
    let dims = [61, 31, 31];
    let (c1, c2) = ([-12.0, 0.0, 0.0], [14.0, 0.0, 0.0]);
    let values = sample(dims, &a, |p| (10.0 - dist(p, c1)).max(6.0 - dist(p, c2)));
    let m = extract_level_set(&values, dims, &a, 0.0, true).unwrap();
    let r = m.report();
    assert_watertight(&r);
    assert_eq!((r.components, r.euler_characteristic), (2, 4), "{r:?}");
    let big = keep_largest_component(&m);
    let rb = big.report();
    assert_watertight(&rb);
    assert_eq!((rb.components, rb.euler_characteristic), (1, 2));
    assert_rel(
        rb.signed_volume_mm3,
        4.0 / 3.0 * PI * 1000.0,
        0.01,
        "bigger sphere volume",
    );
    assert!(big.vertices.iter().all(|&v| dist(v, c1) < 10.5));
}

#[test]
fn occupancy_channels_are_labelled_per_structure() {
    let a = affine([1.0; 3], [-20.0; 3]);
    let dims = [41; 3];
    let n = dims.iter().product::<usize>();
    let mut channels = vec![vec![0.0f32; n]; 7];
    // LV: a ball; Ao: a ball with an island (keep_largest drops the island).
    channels[Structure::LV.index()] = sample(dims, &a, |p| {
        if dist(p, [-8.0, 0.0, 0.0]) < 8.0 {
            1.0
        } else {
            0.0
        }
    });
    channels[Structure::Ao.index()] = sample(dims, &a, |p| {
        let inside = dist(p, [9.0, 0.0, 0.0]) < 7.0 || dist(p, [9.0, 15.0, 15.0]) < 2.0;
        if inside {
            1.0
        } else {
            0.0
        }
    });
    let m = extract_occupancy(&channels, dims, &a).unwrap();
    assert_eq!(
        m.label_set(),
        vec![Structure::LV.label(), Structure::Ao.label()]
    );
    assert_eq!(m.submesh(Structure::Ao.label()).connected_components().1, 2);
    let kept = keep_largest_component(&m);
    for s in [Structure::LV, Structure::Ao] {
        let r = kept.submesh(s.label()).report();
        assert_watertight(&r);
        assert_eq!((r.components, r.euler_characteristic), (1, 2), "{s}: {r:?}");
    }
    assert!(extract_occupancy(&channels[..6], dims, &a).is_err());
}

// ---------------------------------------------------------------------------
// Smoothing

/// RMS of (vertex radius - r).
fn radial_rms(m: &TriMesh, c: [f64; 3], r: f64) -> f64 {
    let s: f64 = m.vertices.iter().map(|&v| (dist(v, c) - r).powi(2)).sum();
    (s / m.vertices.len() as f64).sqrt()
}

#[test]
fn taubin_smoothing_keeps_volume_and_reduces_staircase() {
    // A binary-mask sphere through a LabelMap: staircased at the voxel scale.
    let r = 20.0;
    let c = [0.0, 0.0, 0.0];
    let mut map = LabelMap::isotropic([51, 51, 51], 1.0, [-25.0; 3]);
    for k in 0..51 {
        for j in 0..51 {
            for i in 0..51 {
                if dist(map.world([i as f64, j as f64, k as f64]), c) <= r {
                    let idx = map.index(i, j, k);
                    map.data[idx] = Structure::LV.label();
                }
            }
        }
    }
    let mut m = extract_structure(&map, Structure::LV);
    assert!(m.labels.iter().all(|&l| l == Structure::LV.label()));
    let before = m.report();
    assert_watertight(&before);
    assert_eq!(before.euler_characteristic, 2);
    assert!(extract_structure(&map, Structure::RV).triangles.is_empty());

    let rms0 = radial_rms(&m, c, r);
    let triangles = m.triangles.clone();
    taubin_smooth(&mut m, 20);
    let after = m.report();
    let rms1 = radial_rms(&m, c, r);
    let dv = after.signed_volume_mm3 / before.signed_volume_mm3 - 1.0;
    println!(
        "taubin: volume change {:+.3} %, radial RMS {rms0:.4} -> {rms1:.4} mm",
        100.0 * dv
    );
    assert_eq!(m.triangles, triangles, "connectivity changed");
    assert_watertight(&after);
    assert!(dv.abs() < 0.02, "volume changed by {dv}");
    assert!(rms1 < 0.8 * rms0, "radial RMS {rms0} -> {rms1}");
}

// ---------------------------------------------------------------------------
// The real map

#[test]
fn real_map_surfaces() {
    let Some(real) = real_data(WH_MAP) else {
        return;
    };
    let t0 = Instant::now();
    let map = nifti::read_label_map(&real, LabelConvention::Mmwhs).unwrap();
    let t_read = t0.elapsed();
    // FACTS.md, skimage marching cubes (mL).
    let facts = [
        ("Myo", 87.584),
        ("LA", 97.494),
        ("LV", 48.976),
        ("RA", 113.879),
        ("RV", 66.879),
        ("Ao", 47.909),
        ("PA", 67.365),
    ];
    let t1 = Instant::now();
    for (name, ml) in facts {
        let s: Structure = name.parse().unwrap();
        let ts = Instant::now();
        let m = extract_structure(&map, s);
        let t_extract = ts.elapsed();
        let r = m.report();
        let vol_ml = r.signed_volume_mm3 / 1000.0;
        println!(
            "{name}: {} vertices, {} faces, {vol_ml:.3} mL (FACTS {ml}, {:+.3} %), area {:.0} mm^2, extract {:.0} ms, check {:.0} ms",
            r.vertices,
            r.triangles,
            100.0 * (vol_ml / ml - 1.0),
            r.surface_area_mm2,
            t_extract.as_secs_f64() * 1e3,
            (ts.elapsed() - t_extract).as_secs_f64() * 1e3
        );
        assert_watertight(&r);
        assert_eq!(r.euler_characteristic, 2, "{name}: {r:?}");
        assert_eq!(r.components, 1, "{name}");
        assert!(m.labels.iter().all(|&l| l == s.label()));
        assert_rel(vol_ml, ml, 0.01, name);
    }
    println!(
        "read {:.2} s, 7 structures {:.2} s",
        t_read.as_secs_f64(),
        t1.elapsed().as_secs_f64()
    );
}
