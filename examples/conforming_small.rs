use chdmesh::conforming::{mesh_label_map, ConformingOptions};
use chdmesh::labelmap::LabelMap;
fn main() {
    let n = 30;
    let mut m = LabelMap::isotropic([n, n, n], 1.0, [0.0; 3]);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let d = ((i as f64 - 15.0).powi(2)
                    + (j as f64 - 15.0).powi(2)
                    + (k as f64 - 15.0).powi(2))
                .sqrt();
                let v = m.index(i, j, k);
                if d < 6.0 {
                    m.data[v] = 1
                } else if d < 9.0 {
                    m.data[v] = 5
                }
            }
        }
    }
    let sm: f64 = std::env::args().nth(1).map_or(1.0, |s| s.parse().unwrap());
    let opts = ConformingOptions {
        edge_mm: 1.5,
        smooth_voxels: sm,
        perturb_deg: std::env::var("PB").map_or(12.0, |s| s.parse().unwrap()),
        exude_deg: std::env::var("EB").map_or(12.0, |s| s.parse().unwrap()),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let c = mesh_label_map(&m, &opts);
    match c {
        Ok(c) => {
            println!(
                "{:.1} s: {} verts {} tets {} facets lost {:?}\n{}",
                t.elapsed().as_secs_f64(),
                c.mesh.volume.vertices.len(),
                c.mesh.volume.tets.len(),
                c.mesh.facets.len(),
                c.lost,
                c.log
            );
            let vols = c.mesh.structure_volumes_ml();
            println!("{:?} {:?}", vols, c.voxel_ml);
            for (p, a) in c.mesh.patch_areas() {
                println!("{} {:.1}", p.name(), a);
            }
            let q = chdmesh::tetgen::quality_stats(&c.mesh.volume.vertices, &c.mesh.volume.tets);
            println!("{}", serde_json::to_string(&q).unwrap());
        }
        Err(e) => println!("{e} after {:.1}", t.elapsed().as_secs_f64()),
    }
}
