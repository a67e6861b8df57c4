//! The LDRB rules (module docs of [`crate::export::fibres`]).

use serde::Serialize;

use super::laplace::{basis_gradients, gradient_with, solve_dirichlet, Stiffness};
use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::base::geom::{cross, dot, normalize};
use crate::mesh::io::FibreRule;
use crate::volume::conforming::domains::SolidFace;
use crate::volume::conforming::ConformingMesh;

/// The rule's angles (degrees) and the Laplace solves' tolerance.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FibreOptions {
    pub helix_endo_deg: f64,
    pub helix_epi_deg: f64,
    pub sheet_endo_deg: f64,
    pub sheet_epi_deg: f64,
    pub tolerance: f64,
    /// How the frame turns through the wall.
    pub rule: FibreRule,
}

impl Default for FibreOptions {
    /// Helix +60 to -60 degrees; Bayer et al.'s sheet angles (-65 to 25).
    fn default() -> Self {
        FibreOptions {
            helix_endo_deg: 60.0,
            helix_epi_deg: -60.0,
            sheet_endo_deg: -65.0,
            sheet_epi_deg: 25.0,
            tolerance: 1e-10,
            rule: FibreRule::Linear,
        }
    }
}

/// Fibre, sheet and sheet-normal directions per myocardial cell.
#[derive(Clone, Debug)]
pub struct Fibres {
    /// Indices of the myocardium's cells in the volume, ascending.
    pub cells: Vec<u32>,
    pub fibre: Vec<[f64; 3]>,
    pub sheet: Vec<[f64; 3]>,
    pub normal: Vec<[f64; 3]>,
    /// Nodal fields of the Laplace solves (0 off the myocardium):
    /// transmural depth (0 endo, 1 epi), LV and RV endocardial potentials,
    /// apicobasal (0 apex, 1 base).
    pub phi_epi: Vec<f64>,
    pub phi_lv: Vec<f64>,
    pub phi_rv: Vec<f64>,
    pub psi_ab: Vec<f64>,
    /// CG iterations of each solve.
    pub iterations: [usize; 4],
    /// The apex node (volume index): the epicardial node farthest from the
    /// base's centroid (a pacing site for EP).
    pub apex: u32,
}

/// The myocardium's boundary nodes by role.
struct Boundary {
    lv: Vec<bool>,
    rv: Vec<bool>,
    epi: Vec<bool>,
    base: Vec<bool>,
    apex: usize,
}

fn boundary(mesh: &ConformingMesh) -> Result<Boundary> {
    let n = mesh.volume.vertices.len();
    let mut b = Boundary {
        lv: vec![false; n],
        rv: vec![false; n],
        epi: vec![false; n],
        base: vec![false; n],
        apex: 0,
    };
    for (i, f) in mesh.facets.iter().enumerate() {
        let set = match SolidFace::of_facet(mesh, i) {
            Some(SolidFace::LvEndocardium) => &mut b.lv,
            Some(SolidFace::RvEndocardium) => &mut b.rv,
            Some(SolidFace::Epicardium) => &mut b.epi,
            Some(SolidFace::Base) => &mut b.base,
            None => continue,
        };
        for &v in f {
            set[v as usize] = true;
        }
    }
    for (set, what) in [
        (&b.lv, "LV endocardium (Myo|LV)"),
        (&b.epi, "epicardium (Myo|background)"),
        (
            &b.base,
            "base (Myo against an atrium or great artery, or its epicardium within 6 mm of a valve plane)",
        ),
    ] {
        if !set.iter().any(|&x| x) {
            return Err(Error::Invalid(format!(
                "rule-based fibres: the myocardium has no {what}"
            )));
        }
    }
    Ok(b)
}

/// The apex: the epicardial node (off the base) farthest from the base
/// through the muscle, where the solution of -Laplace(u) = 1 with u = 0 on
/// the base peaks (as fenicsx-ldrb finds it, there over every node). A
/// straight-line distance from the base's centroid can pick the RV's tip or
/// a point beside the LV apex on an irregular heart.
fn apex(
    k: &Stiffness,
    vertices: &[[f64; 3]],
    tets: &[[u32; 4]],
    b: &Boundary,
    tol: f64,
) -> Result<usize> {
    let n = k.len();
    let mut load = vec![0.0; n];
    for t in tets {
        let (_, volume) = basis_gradients(t.map(|i| vertices[i as usize]));
        t.iter().for_each(|&i| load[i as usize] += volume / 4.0);
    }
    let fixed: Vec<Option<f64>> = b.base.iter().map(|&x| x.then_some(0.0)).collect();
    let u = super::laplace::solve_with_load(k, &fixed, Some(&load), tol, 20 * n.max(100))?.u;
    Ok((0..n)
        .filter(|&i| b.epi[i] && !b.base[i])
        .max_by(|&a, &c| u[a].total_cmp(&u[c]).then(c.cmp(&a)))
        .unwrap_or(0))
}

/// The four solves; a node in two sets takes the later set's value.
fn potentials(k: &Stiffness, b: &Boundary, tol: f64) -> Result<([Vec<f64>; 4], [usize; 4])> {
    let n = k.len();
    let field = |sets: &[(&Vec<bool>, f64)]| {
        let mut fixed = vec![None; n];
        for (set, value) in sets {
            for i in 0..n {
                if set[i] {
                    fixed[i] = Some(*value);
                }
            }
        }
        fixed
    };
    let mut apex = vec![false; n];
    apex[b.apex] = true;
    let problems = [
        field(&[(&b.lv, 0.0), (&b.rv, 0.0), (&b.epi, 1.0)]),
        field(&[(&b.epi, 0.0), (&b.rv, 0.0), (&b.lv, 1.0)]),
        field(&[(&b.epi, 0.0), (&b.lv, 0.0), (&b.rv, 1.0)]),
        field(&[(&b.base, 1.0), (&apex, 0.0)]),
    ];
    let mut out: [Vec<f64>; 4] = Default::default();
    let mut iterations = [0; 4];
    for (i, fixed) in problems.iter().enumerate() {
        // Without an RV endocardium its potential is 0 everywhere.
        if i == 2 && !b.rv.iter().any(|&x| x) {
            out[i] = vec![0.0; n];
            continue;
        }
        let s = solve_dirichlet(k, fixed, tol, 20 * n.max(100))?;
        out[i] = s.u;
        iterations[i] = s.iterations;
    }
    Ok((out, iterations))
}

/// Rule-based fibres on `mesh`'s myocardium (module docs).
pub fn rule_based_fibres(mesh: &ConformingMesh, o: &FibreOptions) -> Result<Fibres> {
    let v = &mesh.volume;
    let cells: Vec<u32> = (0..v.tets.len() as u32)
        .filter(|&t| v.regions[t as usize] == Structure::Myo.label())
        .collect();
    if cells.is_empty() {
        return Err(Error::Invalid(
            "rule-based fibres: the mesh has no myocardium".into(),
        ));
    }
    let myo: Vec<[u32; 4]> = cells.iter().map(|&t| v.tets[t as usize]).collect();
    let k = Stiffness::assemble(&v.vertices, &myo)?;
    let mut b = boundary(mesh)?;
    b.apex = apex(&k, &v.vertices, &myo, &b, o.tolerance)?;
    let ([phi_epi, phi_lv, phi_rv, psi_ab], iterations) = potentials(&k, &b, o.tolerance)?;
    let mut out = Fibres {
        cells,
        fibre: Vec::with_capacity(myo.len()),
        sheet: Vec::with_capacity(myo.len()),
        normal: Vec::with_capacity(myo.len()),
        phi_epi: Vec::new(),
        phi_lv: Vec::new(),
        phi_rv: Vec::new(),
        psi_ab: Vec::new(),
        iterations,
        apex: b.apex as u32,
    };
    let nodal =
        [&psi_ab, &phi_epi, &phi_lv, &phi_rv].map(|u| nodal_gradients(&v.vertices, &myo, u));
    for t in &myo {
        let mean = |u: &[f64]| t.iter().map(|&i| u[i as usize]).sum::<f64>() / 4.0;
        let grad = |g: &[[f64; 3]]| -> [f64; 3] {
            std::array::from_fn(|d| t.iter().map(|&i| g[i as usize][d]).sum::<f64>() / 4.0)
        };
        // Bayer's algorithm (and fenicsx-ldrb, in DG0) takes each cell's own
        // P1 gradient; the linear rule the mean of its corners' nodal
        // gradients, defined where all four corners share a Dirichlet value.
        let smoothed = nodal.each_ref().map(|g| grad(g));
        let gradients = match o.rule {
            FibreRule::Linear => smoothed,
            FibreRule::Bayer => {
                let (basis, _) = basis_gradients(t.map(|i| v.vertices[i as usize]));
                let own =
                    [&psi_ab, &phi_epi, &phi_lv, &phi_rv].map(|u| gradient_with(&basis, *t, u));
                std::array::from_fn(|k| {
                    if dot(own[k], own[k]) > 0.0 {
                        own[k]
                    } else {
                        smoothed[k]
                    }
                })
            }
        };
        let q = cell_frame(
            &Depths {
                epi: mean(&phi_epi),
                lv: mean(&phi_lv),
                rv: mean(&phi_rv),
            },
            &gradients,
            o,
        );
        out.fibre.push(q[0]);
        out.sheet.push(q[1]);
        out.normal.push(q[2]);
    }
    (out.phi_epi, out.phi_lv, out.phi_rv, out.psi_ab) = (phi_epi, phi_lv, phi_rv, psi_ab);
    Ok(out)
}

/// Per node, the volume-weighted mean of its cells' gradients of `u`; a
/// cell's direction is then the mean over its corners, defined even where
/// all four corners lie on one Dirichlet patch (their own gradient is 0).
fn nodal_gradients(vertices: &[[f64; 3]], tets: &[[u32; 4]], u: &[f64]) -> Vec<[f64; 3]> {
    let mut sum = vec![[0.0; 3]; vertices.len()];
    let mut weight = vec![0.0; vertices.len()];
    for t in tets {
        let (basis, volume) = basis_gradients(t.map(|i| vertices[i as usize]));
        let g = gradient_with(&basis, *t, u);
        for &i in t {
            for d in 0..3 {
                sum[i as usize][d] += volume * g[d];
            }
            weight[i as usize] += volume;
        }
    }
    sum.iter()
        .zip(&weight)
        .map(|(s, &w)| if w > 0.0 { s.map(|x| x / w) } else { [0.0; 3] })
        .collect()
}

struct Depths {
    epi: f64,
    lv: f64,
    rv: f64,
}

/// One cell's [fibre, sheet, sheet-normal] from its depths and the
/// gradients [apicobasal, epi, LV, RV]: Bayer et al.'s algorithm 1 for the
/// endocardial frame (the septum's LV and RV frames bi-slerped), then a
/// change in the wall. The paper turns the epicardial frame by the
/// depth-interpolated angle and bi-slerps by depth again, which makes the
/// helix 60 - 120 e^2 (30 degrees mid-wall, not the rule it states);
/// [`FibreRule::Bayer`] does that. [`FibreRule::Linear`], the default:
/// the endocardial frame is first given the wall's axes' orientation (the
/// member of its sign class nearest them) and slerped to the epicardial
/// frame at the epicardial angles: frames turned about one axis slerp
/// linearly in the angle, so the helix and sheet angles are linear in depth.
fn cell_frame(d: &Depths, g: &[[f64; 3]; 4], o: &FibreOptions) -> [[f64; 3]; 3] {
    let [ab, epi, lv, rv] = *g;
    let septum = if d.lv + d.rv > 0.0 {
        d.rv / (d.lv + d.rv)
    } else {
        0.0
    };
    let (a_s, b_s) = (
        o.helix_endo_deg * (1.0 - septum) - o.helix_endo_deg * septum,
        o.sheet_endo_deg * (1.0 - septum) - o.sheet_endo_deg * septum,
    );
    let q_lv = axis(ab, [-lv[0], -lv[1], -lv[2]]).map(|q| orient(q, a_s, b_s));
    let q_rv = axis(ab, rv).map(|q| orient(q, a_s, b_s));
    let q_endo = match (q_lv, q_rv) {
        (Some(a), Some(b)) => bislerp(a, b, septum),
        (a, b) => a.or(b).unwrap_or(IDENTITY),
    };
    let q = match (axis(ab, epi), o.rule) {
        (Some(wall), FibreRule::Linear) => {
            let q_epi = orient(wall, o.helix_epi_deg, o.sheet_epi_deg);
            slerp(aligned(q_endo, &wall), q_epi, d.epi)
        }
        (Some(wall), FibreRule::Bayer) => {
            let at = |endo: f64, epi: f64| endo * (1.0 - d.epi) + epi * d.epi;
            let alpha = at(o.helix_endo_deg, o.helix_epi_deg);
            let beta = at(o.sheet_endo_deg, o.sheet_epi_deg);
            bislerp(q_endo, orient(wall, alpha, beta), d.epi)
        }
        (None, _) => q_endo,
    };
    // Columns: fibre, sheet, sheet-normal.
    [
        [q[0][0], q[1][0], q[2][0]],
        [q[0][1], q[1][1], q[2][1]],
        [q[0][2], q[1][2], q[2][2]],
    ]
}

type Mat = [[f64; 3]; 3];
const IDENTITY: Mat = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The frame [circumferential, apicobasal, transmural] as columns, from
/// the apicobasal direction `u` and the transmural `v` (None if either
/// vanishes or they are parallel).
fn axis(u: [f64; 3], v: [f64; 3]) -> Option<Mat> {
    let e1 = normalize(u)?;
    let s = dot(e1, v);
    let e2 = normalize([v[0] - s * e1[0], v[1] - s * e1[1], v[2] - s * e1[2]])?;
    let e0 = cross(e1, e2);
    Some(columns(e0, e1, e2))
}

fn columns(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Mat {
    [[a[0], b[0], c[0]], [a[1], b[1], c[1]], [a[2], b[2], c[2]]]
}

fn mul(a: &Mat, b: &Mat) -> Mat {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Rotates the frame by the helix angle about its transmural axis, then
/// by the sheet angle about the new fibre axis.
fn orient(q: Mat, alpha_deg: f64, beta_deg: f64) -> Mat {
    let (sa, ca) = alpha_deg.to_radians().sin_cos();
    let (sb, cb) = beta_deg.to_radians().sin_cos();
    let ra = [[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]];
    let rb = [[1.0, 0.0, 0.0], [0.0, cb, sb], [0.0, -sb, cb]];
    mul(&mul(&q, &ra), &rb)
}

type Quat = [f64; 4];

fn to_quat(m: &Mat) -> Quat {
    // Shepperd's method: the largest of w, x, y, z first.
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
        ]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [
            (m[2][1] - m[1][2]) / s,
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
        ]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [
            (m[0][2] - m[2][0]) / s,
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
        ]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [
            (m[1][0] - m[0][1]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
        ]
    };
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q.map(|x| x / n)
}

fn to_mat(q: Quat) -> Mat {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn qmul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The member of `a`'s sign class (a times 1, i, j, k, up to sign: the same
/// fibre, sheet and normal axes) whose orientation is nearest `reference`.
fn aligned(a: Mat, reference: &Mat) -> Mat {
    let (qa, qr) = (to_quat(&a), to_quat(reference));
    to_mat(nearest_variant(qa, qr).0)
}

fn nearest_variant(qa: Quat, qb: Quat) -> (Quat, f64) {
    let units = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let mut best = (qa, -1.0);
    for u in units {
        for sign in [1.0, -1.0] {
            let c = qmul(qa, u).map(|x| x * sign);
            let d = qdot(c, qb);
            if d > best.1 {
                best = (c, d);
            }
        }
    }
    best
}

fn qdot(p: Quat, q: Quat) -> f64 {
    p.iter().zip(&q).map(|(x, y)| x * y).sum()
}

/// Quaternion slerp from `a` to `b` by t, the shorter way.
fn slerp(a: Mat, b: Mat, t: f64) -> Mat {
    let (qa, qb) = (to_quat(&a), to_quat(&b));
    let qa = if qdot(qa, qb) < 0.0 {
        qa.map(|x| -x)
    } else {
        qa
    };
    slerp_quat(qa, qb, t)
}

fn slerp_quat(qa: Quat, qb: Quat, t: f64) -> Mat {
    let theta = qdot(qa, qb).clamp(-1.0, 1.0).acos();
    if theta < 1e-9 {
        return to_mat(qb);
    }
    let (wa, wb) = (
        ((1.0 - t) * theta).sin() / theta.sin(),
        (t * theta).sin() / theta.sin(),
    );
    let q: Quat = std::array::from_fn(|i| wa * qa[i] + wb * qb[i]);
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    to_mat(q.map(|x| x / n))
}

/// Bayer et al.'s bi-slerp: of the frames equal to `a` up to the sign of
/// two axes (a times 1, i, j, k), the one nearest `b`, slerped to `b` by t.
fn bislerp(a: Mat, b: Mat, t: f64) -> Mat {
    let (qa, qb) = (to_quat(&a), to_quat(&b));
    slerp_quat(nearest_variant(qa, qb).0, qb, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat, b: &Mat) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < 1e-9))
    }

    #[test]
    fn quaternions_round_trip_and_bislerp_ends_at_its_inputs() {
        let a = orient(axis([0.0, 0.0, 1.0], [1.0, 0.2, 0.0]).unwrap(), 35.0, -20.0);
        let b = orient(axis([0.1, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap(), -50.0, 10.0);
        assert!(close(&to_mat(to_quat(&a)), &a));
        assert!(close(&to_mat(to_quat(&b)), &b));
        assert!(close(&bislerp(a, b, 1.0), &b));
        // At t = 0 the frame is a's up to the signs of two axes.
        let s = bislerp(a, b, 0.0);
        for j in 0..3 {
            let d: f64 = (0..3).map(|i| s[i][j] * a[i][j]).sum();
            assert!((d.abs() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn the_helix_angle_turns_the_fibre_from_circumferential_towards_the_base() {
        // Apicobasal +z, transmural +x: circumferential is z x x = +y.
        let q = orient(axis([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap(), 60.0, 0.0);
        let f = [q[0][0], q[1][0], q[2][0]];
        let want = [0.0, 60f64.to_radians().cos(), 60f64.to_radians().sin()];
        assert!((0..3).all(|i| (f[i] - want[i]).abs() < 1e-12), "{f:?}");
    }
}
