//! Rule-based fibres (src/fibres/) on an analytic LV: a truncated prolate
//! ellipsoidal shell of myocardium around an LV cavity, capped by an LA
//! slab (so the base is Myo|LA), meshed by the conforming mesher. The
//! helix angle, measured against the ellipsoid's own circumferential and
//! longitudinal directions, must follow the rule (+60 degrees at the
//! endocardium to -60 at the epicardium, linear in depth) within 5 degrees.

use chdmesh::base::anatomy::Structure;
use chdmesh::export::fibres::{rule_based_fibres, FibreOptions};
use chdmesh::labelmap::LabelMap;
use chdmesh::volume::conforming::{mesh_label_map, ConformingOptions};

/// Semi-axes (x = y, z) of the endocardium and epicardium, mm; the base
/// plane is z = BASE_Z, the LA slab above it.
const ENDO: (f64, f64) = (18.0, 36.0);
const EPI: (f64, f64) = (27.0, 45.0);
const BASE_Z: f64 = 12.0;
const SPACING: f64 = 1.0;

fn inside(p: [f64; 3], (r, h): (f64, f64)) -> bool {
    (p[0] / r).powi(2) + (p[1] / r).powi(2) + (p[2] / h).powi(2) <= 1.0
}

fn shell() -> LabelMap {
    shell_with(true)
}

/// The shell, with or without the LA slab over its base.
fn shell_with(base: bool) -> LabelMap {
    let n = [64, 64, 72];
    let origin = [-31.5, -31.5, -49.5];
    let mut m = LabelMap::isotropic(n, SPACING, origin);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = [
                    origin[0] + i as f64 * SPACING,
                    origin[1] + j as f64 * SPACING,
                    origin[2] + k as f64 * SPACING,
                ];
                let label = if p[2] > BASE_Z {
                    (base && p[2] < BASE_Z + 6.0 && p[0].hypot(p[1]) < EPI.0 - 2.0)
                        .then_some(Structure::LA)
                } else if inside(p, ENDO) {
                    Some(Structure::LV)
                } else if inside(p, EPI) {
                    Some(Structure::Myo)
                } else {
                    None
                };
                let v = m.index(i, j, k);
                m.data[v] = label.map_or(0, Structure::label);
            }
        }
    }
    m
}

#[test]
fn helix_angles_follow_the_rule_on_an_ellipsoidal_shell() {
    let c = mesh_label_map(
        &shell(),
        &ConformingOptions {
            edge_mm: 2.5,
            ..ConformingOptions::default()
        },
    )
    .unwrap();
    let o = FibreOptions::default();
    let f = rule_based_fibres(&c.mesh, &o).unwrap();
    eprintln!(
        "{} myocardial cells, CG iterations {:?}",
        f.cells.len(),
        f.iterations
    );
    let linear = |e: f64| o.helix_endo_deg * (1.0 - e) + o.helix_epi_deg * e;
    let (means, worst) = helix_error_by_band(&c.mesh, &f, linear);
    for (name, mean) in ["endo", "mid", "epi"].iter().zip(means) {
        eprintln!("{name}: mean helix - rule {mean:.2} deg");
        assert!(mean.abs() < 5.0, "{name}: mean error {mean}");
    }
    eprintln!("largest difference {worst:.2} deg");
    assert!(worst < 10.0, "largest error {worst} deg");
    // Same mesh, same fibres, bit for bit.
    let again = rule_based_fibres(&c.mesh, &o).unwrap();
    assert_eq!(again.fibre, f.fibre);
    // Bayer et al.'s algorithm as written (fenicsx-ldrb's reading) does not
    // follow the linear rule: it gives 60 - 120 e^2 (the epicardial frame
    // at the depth's angle, slerped by depth again), about 29 degrees more
    // than the rule over the middle third of the wall; past e = 0.75 its
    // bi-slerp takes the other member of the fibre's sign class, 180
    // degrees on, so the epicardial third is neither curve.
    let bayer = FibreOptions {
        rule: chdmesh::mesh::io::FibreRule::Bayer,
        ..o
    };
    let fb = rule_based_fibres(&c.mesh, &bayer).unwrap();
    let (means, _) = helix_error_by_band(&c.mesh, &fb, linear);
    eprintln!("bayer - linear rule by band: {means:?}");
    assert!(means[1] > 15.0, "mid-wall: {means:?}");
    let (means, _) = helix_error_by_band(&c.mesh, &fb, |e| 60.0 - 120.0 * e * e);
    eprintln!("bayer - (60 - 120 e^2) by band: {means:?}");
    assert!(means[..2].iter().all(|m| m.abs() < 5.0), "{means:?}");
}

/// Mean helix angle minus `rule(depth)` in the endocardial, mid-wall and
/// epicardial thirds of the shell's wall, away from apex and base (each
/// band holding over 50 cells), and the largest difference.
fn helix_error_by_band(
    mesh: &chdmesh::volume::conforming::ConformingMesh,
    f: &chdmesh::export::fibres::Fibres,
    rule: impl Fn(f64) -> f64,
) -> ([f64; 3], f64) {
    let v = &mesh.volume;
    let mut bands = [(0.0, 0usize); 3];
    let mut worst: f64 = 0.0;
    for (k, &t) in f.cells.iter().enumerate() {
        let corners = v.tets[t as usize];
        let centre: [f64; 3] = std::array::from_fn(|d| {
            corners
                .iter()
                .map(|&i| v.vertices[i as usize][d])
                .sum::<f64>()
                / 4.0
        });
        // Away from the apex and the base, where the frame is not the
        // ellipsoid's.
        if centre[2] > 0.0 || centre[2] < -25.0 {
            continue;
        }
        let depth = corners.iter().map(|&i| f.phi_epi[i as usize]).sum::<f64>() / 4.0;
        // Fibres are axes: angles 180 degrees apart are the same.
        let difference = fold(helix_deg(centre, f.fibre[k]) - rule(depth));
        worst = worst.max(difference.abs());
        let band = ((depth * 3.0) as usize).min(2);
        bands[band].0 += difference;
        bands[band].1 += 1;
    }
    for (_, n) in bands {
        assert!(n > 50, "{n} cells in a band");
    }
    (bands.map(|(sum, n)| sum / n as f64), worst)
}

/// The helix angle of fibre `f` at `p`: from the circumferential direction
/// (z x n, n the outward normal of the confocal-ish ellipsoid through p)
/// towards the base (+z), folded into (-90, 90] as fibres have no sign.
fn helix_deg(p: [f64; 3], f: [f64; 3]) -> f64 {
    let (r, h) = ((ENDO.0 + EPI.0) / 2.0, (ENDO.1 + EPI.1) / 2.0);
    let n = unit([p[0] / (r * r), p[1] / (r * r), p[2] / (h * h)]);
    let c = unit([-n[1], n[0], 0.0]);
    let l = [
        n[1] * c[2] - n[2] * c[1],
        n[2] * c[0] - n[0] * c[2],
        n[0] * c[1] - n[1] * c[0],
    ];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    fold(dot(f, l).atan2(dot(f, c)).to_degrees())
}

/// An angle between axes, folded into (-90, 90].
fn fold(mut a: f64) -> f64 {
    while a > 90.0 {
        a -= 180.0;
    }
    while a <= -90.0 {
        a += 180.0;
    }
    a
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    a.map(|x| x / n)
}

#[test]
fn a_myocardium_without_a_base_is_a_clear_error() {
    let c = mesh_label_map(
        &shell_with(false),
        &ConformingOptions {
            edge_mm: 3.0,
            ..ConformingOptions::default()
        },
    )
    .unwrap();
    let e = rule_based_fibres(&c.mesh, &FibreOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no base"), "{e}");
}
