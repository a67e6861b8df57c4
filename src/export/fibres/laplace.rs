//! Laplace-Dirichlet problems on a tetrahedral mesh: the P1 (linear) finite
//! element stiffness matrix, assembled once into compressed rows, and a
//! Jacobi-preconditioned conjugate gradient for the free nodes. The
//! rule-based fibres solve four of these on the myocardium; they are small
//! (tens of thousands of nodes) and well conditioned enough that a
//! preconditioned CG of our own beats pulling in a sparse direct solver.
//!
//! Deterministic: the rows are assembled and summed in a fixed order and
//! the iteration is serial.

use crate::base::error::{Error, Result};
use crate::base::geom::{cross, dot, sub};

/// A symmetric sparse matrix in compressed rows (each row's columns sorted).
#[derive(Clone, Debug)]
pub struct Stiffness {
    row_start: Vec<usize>,
    cols: Vec<u32>,
    values: Vec<f64>,
}

/// The gradients of a tet's four P1 basis functions and its volume (a
/// gradient is constant in a linear tet).
pub fn basis_gradients(p: [[f64; 3]; 4]) -> ([[f64; 3]; 4], f64) {
    let (e1, e2, e3) = (sub(p[1], p[0]), sub(p[2], p[0]), sub(p[3], p[0]));
    let det = dot(e1, cross(e2, e3));
    // Rows of the inverse Jacobian: the gradients of barycentrics 1..3.
    let g1 = cross(e2, e3).map(|x| x / det);
    let g2 = cross(e3, e1).map(|x| x / det);
    let g3 = cross(e1, e2).map(|x| x / det);
    let g0 = [
        -g1[0] - g2[0] - g3[0],
        -g1[1] - g2[1] - g3[1],
        -g1[2] - g2[2] - g3[2],
    ];
    ([g0, g1, g2, g3], det / 6.0)
}

/// The gradient of a P1 field `u` in tet `t`.
pub fn gradient(vertices: &[[f64; 3]], t: [u32; 4], u: &[f64]) -> [f64; 3] {
    let (g, _) = basis_gradients(t.map(|i| vertices[i as usize]));
    gradient_with(&g, t, u)
}

/// [`gradient`] from the tet's basis gradients, when they are at hand.
pub fn gradient_with(g: &[[f64; 3]; 4], t: [u32; 4], u: &[f64]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (k, gk) in g.iter().enumerate() {
        let uk = u[t[k] as usize];
        for d in 0..3 {
            out[d] += uk * gk[d];
        }
    }
    out
}

impl Stiffness {
    /// The P1 Laplacian of `tets` (positively oriented) over `n` nodes.
    pub fn assemble(vertices: &[[f64; 3]], tets: &[[u32; 4]]) -> Result<Stiffness> {
        let n = vertices.len();
        let mut entries: Vec<(u32, u32, f64)> = Vec::with_capacity(16 * tets.len());
        for (i, t) in tets.iter().enumerate() {
            let (g, volume) = basis_gradients(t.map(|v| vertices[v as usize]));
            if volume.is_nan() || volume <= 0.0 {
                return Err(Error::Invalid(format!(
                    "tet {i} has volume {volume}: the Laplace problem needs positive cells"
                )));
            }
            for a in 0..4 {
                for b in 0..4 {
                    entries.push((t[a], t[b], volume * dot(g[a], g[b])));
                }
            }
        }
        entries.sort_by_key(|e| (e.0, e.1));
        let mut row_start = vec![0usize; n + 1];
        let (mut cols, mut values) = (Vec::new(), Vec::new());
        let mut k = 0;
        for r in 0..n as u32 {
            while k < entries.len() && entries[k].0 == r {
                let c = entries[k].1;
                let mut v = 0.0;
                while k < entries.len() && entries[k].0 == r && entries[k].1 == c {
                    v += entries[k].2;
                    k += 1;
                }
                cols.push(c);
                values.push(v);
            }
            row_start[r as usize + 1] = cols.len();
        }
        Ok(Stiffness {
            row_start,
            cols,
            values,
        })
    }

    pub fn len(&self) -> usize {
        self.row_start.len() - 1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let span = self.row_start[r]..self.row_start[r + 1];
        self.cols[span.clone()]
            .iter()
            .zip(&self.values[span])
            .map(|(&c, &v)| (c as usize, v))
    }

    fn diagonal(&self, r: usize) -> f64 {
        self.row(r).find(|&(c, _)| c == r).map_or(0.0, |(_, v)| v)
    }
}

/// A solved Laplace problem.
#[derive(Clone, Debug)]
pub struct Solution {
    /// The field at every node (the fixed ones at their values).
    pub u: Vec<f64>,
    pub iterations: usize,
    /// Final residual norm over the right-hand side's.
    pub relative_residual: f64,
}

/// Solves `K u = 0` on the free nodes with `u = fixed[i]` where given.
/// Nodes in no cell (zero rows) keep 0. Errors when nothing is fixed or CG
/// does not reach `tolerance` in `max_iterations`.
pub fn solve_dirichlet(
    k: &Stiffness,
    fixed: &[Option<f64>],
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution> {
    solve_with_load(k, fixed, None, tolerance, max_iterations)
}

/// [`solve_dirichlet`] of K u = f, `load` the nodal load vector f (a
/// Poisson problem; `None`: 0).
pub fn solve_with_load(
    k: &Stiffness,
    fixed: &[Option<f64>],
    load: Option<&[f64]>,
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution> {
    let n = k.len();
    if fixed.len() != n || !fixed.iter().any(Option::is_some) {
        return Err(Error::Invalid(
            "a Laplace problem needs a value fixed on at least one node".into(),
        ));
    }
    let mut u: Vec<f64> = fixed.iter().map(|f| f.unwrap_or(0.0)).collect();
    let free: Vec<bool> = (0..n)
        .map(|i| fixed[i].is_none() && k.diagonal(i) > 0.0)
        .collect();
    // K_ff x = b, b = -K_fd u_d.
    let apply = |x: &[f64], out: &mut [f64], only_free: bool| {
        for r in 0..n {
            out[r] = if free[r] {
                k.row(r)
                    .filter(|&(c, _)| !only_free || free[c])
                    .map(|(c, v)| v * x[c])
                    .sum()
            } else {
                0.0
            };
        }
    };
    let mut b = vec![0.0; n];
    apply(&u, &mut b, false);
    b.iter_mut().for_each(|x| *x = -*x);
    if let Some(f) = load {
        for i in (0..n).filter(|&i| free[i]) {
            b[i] += f[i];
        }
    }
    let inverse_diagonal: Vec<f64> = (0..n)
        .map(|r| if free[r] { 1.0 / k.diagonal(r) } else { 0.0 })
        .collect();
    let (x, iterations, relative_residual) =
        pcg(&apply, &b, &inverse_diagonal, tolerance, max_iterations);
    for i in (0..n).filter(|&i| free[i]) {
        u[i] = x[i];
    }
    if relative_residual > tolerance {
        return Err(Error::Invalid(format!(
            "the Laplace solve stopped at relative residual {relative_residual:.2e} after {iterations} iterations"
        )));
    }
    Ok(Solution {
        u,
        iterations,
        relative_residual,
    })
}

/// `apply(x, out, only_free)`: out = K x on the free rows (0 elsewhere),
/// with only the free columns when `only_free`.
type Apply<'a> = &'a dyn Fn(&[f64], &mut [f64], bool);

/// Jacobi-preconditioned CG from 0 on the free rows (`apply` with
/// `only_free`); returns the solution, iterations and relative residual.
fn pcg(
    apply: Apply,
    b: &[f64],
    inverse_diagonal: &[f64],
    tolerance: f64,
    max_iterations: usize,
) -> (Vec<f64>, usize, f64) {
    let n = b.len();
    let dotn = |a: &[f64], c: &[f64]| a.iter().zip(c).map(|(x, y)| x * y).sum::<f64>();
    let b_norm = dotn(b, b).sqrt();
    let mut x = vec![0.0; n];
    if b_norm == 0.0 {
        return (x, 0, 0.0);
    }
    let mut r = b.to_vec();
    let mut z: Vec<f64> = r.iter().zip(inverse_diagonal).map(|(a, d)| a * d).collect();
    let mut p = z.clone();
    let mut rz = dotn(&r, &z);
    let mut q = vec![0.0; n];
    for it in 1..=max_iterations {
        apply(&p, &mut q, true);
        let alpha = rz / dotn(&p, &q);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        let rel = dotn(&r, &r).sqrt() / b_norm;
        if rel <= tolerance {
            return (x, it, rel);
        }
        for i in 0..n {
            z[i] = r[i] * inverse_diagonal[i];
        }
        let rz_next = dotn(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    let rel = dotn(&r, &r).sqrt() / b_norm;
    (x, max_iterations, rel)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube of 6 tets per cell, `n` cells a side.
    fn cube(n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 4]>) {
        let id = |i: usize, j: usize, k: usize| (i + (n + 1) * (j + (n + 1) * k)) as u32;
        let mut v = Vec::new();
        for k in 0..=n {
            for j in 0..=n {
                for i in 0..=n {
                    v.push([
                        i as f64 / n as f64,
                        j as f64 / n as f64,
                        k as f64 / n as f64,
                    ]);
                }
            }
        }
        let mut t = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let c = |a: usize, b: usize, d: usize| id(i + a, j + b, k + d);
                    let (p0, p7) = (c(0, 0, 0), c(1, 1, 1));
                    let ring = [
                        c(1, 0, 0),
                        c(1, 1, 0),
                        c(0, 1, 0),
                        c(0, 1, 1),
                        c(0, 0, 1),
                        c(1, 0, 1),
                    ];
                    for s in 0..6 {
                        let mut tet = [p0, ring[s], ring[(s + 1) % 6], p7];
                        let pts = tet.map(|q| v[q as usize]);
                        if basis_gradients(pts).1 < 0.0 {
                            tet.swap(1, 2);
                        }
                        t.push(tet);
                    }
                }
            }
        }
        (v, t)
    }

    #[test]
    fn a_linear_field_is_reproduced_exactly() {
        let (v, t) = cube(4);
        let k = Stiffness::assemble(&v, &t).unwrap();
        // Fixed on the faces x = 0 (0) and x = 1 (1): the solution is u = x.
        let fixed: Vec<Option<f64>> = v
            .iter()
            .map(|p| (p[0] == 0.0 || p[0] == 1.0).then_some(p[0]))
            .collect();
        let s = solve_dirichlet(&k, &fixed, 1e-12, 500).unwrap();
        for (p, u) in v.iter().zip(&s.u) {
            assert!((u - p[0]).abs() < 1e-9, "{p:?}: {u}");
        }
        let g = gradient(&v, t[7], &s.u);
        assert!((g[0] - 1.0).abs() < 1e-9 && g[1].abs() < 1e-9 && g[2].abs() < 1e-9);
    }

    #[test]
    fn rows_sum_to_zero_and_nothing_fixed_is_an_error() {
        let (v, t) = cube(2);
        let k = Stiffness::assemble(&v, &t).unwrap();
        for r in 0..k.len() {
            assert!(k.row(r).map(|(_, x)| x).sum::<f64>().abs() < 1e-12);
        }
        assert!(solve_dirichlet(&k, &vec![None; v.len()], 1e-10, 10).is_err());
        let mut flipped = t.clone();
        flipped[0].swap(0, 1);
        assert!(Stiffness::assemble(&v, &flipped).is_err());
    }
}
