//! Contacts that segmentation noise cannot make: a shared voxel face counts
//! as a connection only where both of its voxels lie in the bulk of the two
//! structures, not in a thin sheet or a bridge a few voxels wide.
//!
//! A voxel `p` of structure A touching B is a *core* voxel of the contact
//! when every voxel centre closer than [`MIN_CONTACT_DEPTH_MM`] to `p` is A
//! or B (outside the grid counts as neither). A one-voxel sheet of A lying
//! on B has a third label right behind it; a bridge 1-3 voxels across at CT
//! resolution (0.5 mm) has one beside it; the centre of a 3 mm septal
//! defect does not. At coarse grids (voxels of 1.3 mm and more) every
//! voxel passes: a bridge there cannot be told from a small defect.

use rayon::prelude::*;

use super::NL;
use crate::labelmap::LabelMap;

/// Depth (mm) both voxels of a contact face must have in A and B together.
pub const MIN_CONTACT_DEPTH_MM: f64 = 1.3;

/// Voxel offsets (di, dj, dk) whose world length is below `depth_mm`,
/// the centre excluded.
fn ball(map: &LabelMap, depth_mm: f64) -> Vec<[isize; 3]> {
    let s = map.spacing();
    let r: [isize; 3] = std::array::from_fn(|a| (depth_mm / s[a]).ceil() as isize);
    let mut out = Vec::new();
    for dk in -r[2]..=r[2] {
        for dj in -r[1]..=r[1] {
            for di in -r[0]..=r[0] {
                let w = map.world([di as f64, dj as f64, dk as f64]);
                let o = map.world([0.0; 3]);
                let d =
                    ((w[0] - o[0]).powi(2) + (w[1] - o[1]).powi(2) + (w[2] - o[2]).powi(2)).sqrt();
                if (di, dj, dk) != (0, 0, 0) && d < depth_mm {
                    out.push([di, dj, dk]);
                }
            }
        }
    }
    out
}

/// Whether every voxel of `ball` around `(i, j, k)` is labelled `a` or `b`.
fn is_core(map: &LabelMap, ijk: [usize; 3], ball: &[[isize; 3]], a: u8, b: u8) -> bool {
    ball.iter().all(|o| {
        let mut q = [0usize; 3];
        for ax in 0..3 {
            let x = ijk[ax] as isize + o[ax];
            if x < 0 || x >= map.dims[ax] as isize {
                return false;
            }
            q[ax] = x as usize;
        }
        let l = map.get(q[0], q[1], q[2]);
        l == a || l == b
    })
}

/// Areas (mm^2) of the core contact faces between every two blood pools
/// (symmetric; zero for the myocardium and background).
pub fn core_contact_areas(map: &LabelMap, depth_mm: f64) -> [[f64; NL]; NL] {
    let ball = ball(map, depth_mm);
    let [nx, ny, nz] = map.dims;
    let face_area = super::face_areas(map);
    let pool =
        |l: u8| crate::base::anatomy::Structure::from_label(l).is_some_and(|s| s.is_blood_pool());
    let per_slab: Vec<[[f64; NL]; NL]> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut area = [[0.0; NL]; NL];
            for j in 0..ny {
                for i in 0..nx {
                    let a = map.get(i, j, k);
                    if !pool(a) {
                        continue;
                    }
                    for (ax, next) in [[i + 1, j, k], [i, j + 1, k], [i, j, k + 1]]
                        .into_iter()
                        .enumerate()
                    {
                        if next[ax] >= map.dims[ax] {
                            continue;
                        }
                        let b = map.get(next[0], next[1], next[2]);
                        if b != a
                            && pool(b)
                            && is_core(map, [i, j, k], &ball, a, b)
                            && is_core(map, next, &ball, a, b)
                        {
                            area[a as usize][b as usize] += face_area[ax];
                        }
                    }
                }
            }
            area
        })
        .collect();
    let mut total = [[0.0; NL]; NL];
    for slab in &per_slab {
        for (t, x) in total.iter_mut().flatten().zip(slab.iter().flatten()) {
            *t += x;
        }
    }
    // Faces were counted from the lower voxel: make the table symmetric.
    let mut area = total;
    for (a, row) in area.iter_mut().enumerate() {
        for (b, x) in row.iter_mut().enumerate() {
            *x = total[a][b] + total[b][a];
        }
    }
    area
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two 6-voxel-thick slabs of LV and RV, joined through a hole in a
    /// wall of Myo: `hole` voxels across.
    fn septum_with_hole(hole: usize, spacing: f64) -> LabelMap {
        let n = 20;
        let mut m = LabelMap::isotropic([n, n, n], spacing, [0.0; 3]);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let in_hole = (8..8 + hole).contains(&j) && (8..8 + hole).contains(&k);
                    let l = match i {
                        0..=7 => 1,
                        8 if in_hole => 1,
                        9 if in_hole => 2,
                        8..=9 => 5,
                        _ => 2,
                    };
                    let v = m.index(i, j, k);
                    m.data[v] = l;
                }
            }
        }
        m
    }

    #[test]
    fn bridges_have_no_core_and_defects_do() {
        // At CT resolution (0.5 mm) a 3-voxel hole (1.5 mm) is a bridge; an
        // 8-voxel one (4 mm) a defect.
        let core =
            |hole, s| core_contact_areas(&septum_with_hole(hole, s), MIN_CONTACT_DEPTH_MM)[1][2];
        assert_eq!(core(1, 0.5), 0.0);
        assert_eq!(core(3, 0.5), 0.0);
        assert!(core(8, 0.5) > 0.0);
        // At 1.25 mm, 3 voxels (3.75 mm) are a small defect; 2 are not.
        assert!(core(3, 1.25) > 0.0);
        assert_eq!(core(2, 1.25), 0.0);
    }
}
