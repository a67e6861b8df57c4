//! Surfaces back to label maps: exact on the voxel surfaces of a real
//! segmentation, and the right volume and shells for analytic shapes.

use crate::util::{self, real_data, WH_MAP};
use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::labelmap::{nifti, LabelMap};
use chdmesh::mesh::{self, rasterize, TriMesh};
use nalgebra::Matrix4;

#[test]
fn voxel_surfaces_of_the_real_map_rasterise_back_exactly() {
    let Some(real) = real_data(WH_MAP) else {
        return;
    };
    let map = nifti::read_label_map(&real, LabelConvention::ImageChd).unwrap();
    // Every structure's marching surface passes halfway between centres, so
    // parity at the centres must give the map back voxel for voxel (where
    // two structures' surfaces share faces, the first in order wins, which
    // is the only label such a centre can have).
    let parts: Vec<TriMesh> = Structure::ALL
        .iter()
        .map(|&s| mesh::extract_structure(&map, s))
        .collect();
    let back = rasterize(&TriMesh::merge(&parts), map.dims, map.affine).unwrap();
    let differ = map
        .data
        .iter()
        .zip(&back.data)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(differ, 0, "{differ} voxels differ");
    assert!(map.data.iter().filter(|&&l| l > 0).count() > 100_000);
}

fn sphere(radius: f64, centre: [f64; 3], label: u8, inward: bool) -> TriMesh {
    let (v, t) = util::icosphere(5);
    TriMesh {
        vertices: v
            .iter()
            .map(|p| std::array::from_fn(|a| centre[a] + radius * p[a]))
            .collect(),
        triangles: t
            .iter()
            .map(|f| if inward { [f[0], f[2], f[1]] } else { *f })
            .collect(),
        labels: vec![label; t.len()],
    }
}

#[test]
fn spheres_and_shells_have_their_volume() {
    let grid = |h: f64| {
        let mut a = Matrix4::identity();
        for ax in 0..3 {
            a[(ax, ax)] = h;
            a[(ax, 3)] = -32.0 + 0.37 * ax as f64;
        }
        a
    };
    let h = 0.5;
    let affine = grid(h);
    let dims = [130, 128, 129];
    let ball = sphere(20.0, [1.0, -2.0, 0.5], Structure::LV.label(), false);
    let map = rasterize(&ball, dims, affine).unwrap();
    let vol = map.count(Structure::LV) as f64 * h * h * h;
    // The level-5 icosphere's volume is 0.35 % below the ball's.
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 20f64.powi(3);
    assert!((vol / exact - 1.0).abs() < 0.01, "{vol} vs {exact}");
    // A shell: outer 20 mm, inner 12 mm (inner wall facing inward), as Myo.
    let mut shell = sphere(20.0, [1.0, -2.0, 0.5], Structure::Myo.label(), false);
    let inner = sphere(12.0, [1.0, -2.0, 0.5], Structure::Myo.label(), true);
    shell = TriMesh::merge(&[shell, inner]);
    let cavity = sphere(12.0, [1.0, -2.0, 0.5], Structure::LV.label(), false);
    let both = rasterize(&TriMesh::merge(&[shell, cavity]), dims, affine).unwrap();
    let v_myo = both.count(Structure::Myo) as f64 * h * h * h;
    let v_lv = both.count(Structure::LV) as f64 * h * h * h;
    let e_lv = 4.0 / 3.0 * std::f64::consts::PI * 12f64.powi(3);
    assert!((v_lv / e_lv - 1.0).abs() < 0.02, "{v_lv} vs {e_lv}");
    assert!(((v_myo + v_lv) / exact - 1.0).abs() < 0.01);
    // Centre and a point in the wall.
    let at = |m: &LabelMap, p: [f64; 3]| {
        let i: [usize; 3] = std::array::from_fn(|a| ((p[a] - affine[(a, 3)]) / h).round() as usize);
        m.data[m.index(i[0], i[1], i[2])]
    };
    assert_eq!(at(&both, [1.0, -2.0, 0.5]), Structure::LV.label());
    assert_eq!(at(&both, [17.0, -2.0, 0.5]), Structure::Myo.label());
    assert_eq!(at(&both, [25.0, -2.0, 0.5]), 0);
    // A grid around the mesh holds all of it.
    let (d, a) = mesh::rasterize::grid_around(&ball, 1.0, 3.0).unwrap();
    let m = rasterize(&ball, d, a).unwrap();
    let v1 = m.count(Structure::LV) as f64;
    assert!((v1 / exact - 1.0).abs() < 0.02, "{v1}");
    assert!(mesh::rasterize::grid_around(&TriMesh::default(), 1.0, 0.0).is_err());
}
