use chdmesh::anatomy::LabelConvention;
use chdmesh::conforming::{mesh_label_map, ConformingOptions};
use chdmesh::labelmap::{nifti, resample};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let map =
        nifti::read_label_map(std::path::Path::new(&args[1]), LabelConvention::Mmwhs).unwrap();
    let sp: f64 = args[2].parse().unwrap();
    let edge: f64 = args[3].parse().unwrap();
    let map = if sp > 0.0 {
        resample::resample_isotropic(&map, sp)
    } else {
        map
    };
    println!("dims {:?}", map.dims);
    let opts = ConformingOptions {
        edge_mm: edge,
        smooth_voxels: std::env::var("SM").map_or(1.0, |s| s.parse().unwrap()),
        perturb_deg: std::env::var("PB").map_or(12.0, |s| s.parse().unwrap()),
        exude_deg: std::env::var("EB").map_or(12.0, |s| s.parse().unwrap()),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let c = mesh_label_map(&map, &opts).unwrap();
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
    for s in chdmesh::anatomy::Structure::ALL {
        let l = s.label() as usize;
        println!(
            "{} mesh {:.2} voxel {:.2} ({:+.2}%)",
            s.name(),
            vols[l],
            c.voxel_ml[l],
            100.0 * (vols[l] / c.voxel_ml[l] - 1.0)
        );
    }
    let q = chdmesh::tetgen::quality_stats(&c.mesh.volume.vertices, &c.mesh.volume.tets);
    println!("{}", serde_json::to_string(&q).unwrap());
    for (p, a) in c.mesh.patch_areas() {
        println!("{} {:.1}", p.name(), a);
    }
    let t = std::time::Instant::now();
    let pairs = chdmesh::cgal::complex_intersections(&c.mesh.complex()).unwrap();
    println!(
        "complex crossings {} ({:.2} s)",
        pairs.len(),
        t.elapsed().as_secs_f64()
    );
}
