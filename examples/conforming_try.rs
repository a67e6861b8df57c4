//! Dev tool: the conforming mesher on a label map (MMWHS labels), with its
//! volumes against the voxels, quality, patches and complex crossings.
//! Usage: conforming_try MAP SPACING_MM(0 = as is) EDGE_MM
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::labelmap::{nifti, resample};
use chdmesh::volume::conforming::{mesh_label_map, ConformingOptions};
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
    // The defaults, with PB / EB / SM overriding perturbation, exudation and
    // smoothing for experiments.
    let d = ConformingOptions::default();
    let env = |k: &str, v: f64| std::env::var(k).map_or(v, |s| s.parse().unwrap());
    let opts = ConformingOptions {
        edge_mm: edge,
        smooth_voxels: env("SM", d.smooth_voxels),
        perturb_deg: env("PB", d.perturb_deg),
        exude_deg: env("EB", d.exude_deg),
        cell_size_ratio: env("CS", d.cell_size_ratio),
        odt_iterations: env("OD", d.odt_iterations as f64) as u32,
        facet_distance_ratio: env("FD", d.facet_distance_ratio),
        ..d
    };
    let t = std::time::Instant::now();
    let c = mesh_label_map(&map, &opts).unwrap();
    println!(
        "{:.1} s: {} verts {} tets {} facets lost {:?} pinches {:?}\n{}",
        t.elapsed().as_secs_f64(),
        c.mesh.volume.vertices.len(),
        c.mesh.volume.tets.len(),
        c.mesh.facets.len(),
        c.lost,
        c.pinches,
        c.log
    );
    let vols = c.mesh.structure_volumes_ml();
    for s in chdmesh::base::anatomy::Structure::ALL {
        let l = s.label() as usize;
        println!(
            "{} mesh {:.2} voxel {:.2} ({:+.2}%)",
            s.name(),
            vols[l],
            c.voxel_ml[l],
            100.0 * (vols[l] / c.voxel_ml[l] - 1.0)
        );
    }
    let q = chdmesh::mesh::quality::quality_stats(&c.mesh.volume.vertices, &c.mesh.volume.tets);
    println!("{}", serde_json::to_string(&q).unwrap());
    for (p, a) in c.mesh.patch_areas() {
        println!("{} {:.1}", p.name(), a);
    }
    let t = std::time::Instant::now();
    let pairs = chdmesh::ffi::cgal::complex_intersections(&c.mesh.complex()).unwrap();
    println!(
        "complex crossings {} ({:.2} s)",
        pairs.len(),
        t.elapsed().as_secs_f64()
    );
}
