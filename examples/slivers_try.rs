//! Dev tool: the sliver pass on a conforming `volume.vtu` (a cached type
//! template, a `chdmesh mesh` output): cells under the target before and
//! after, what each move did, and the volumes per structure.
//! Usage: slivers_try VOLUME.vtu TARGET_DEG
use chdmesh::mesh::untangle::signed_volume;
use chdmesh::volume::conforming::{pinches, remove_slivers};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut v = chdmesh::mesh::io::read_volume(std::path::Path::new(&args[1])).unwrap();
    let target: f64 = args[2].parse().unwrap();
    let volumes = |m: &chdmesh::mesh::TetMesh| {
        let mut ml = [0.0; 8];
        for (c, &r) in m.tets.iter().zip(&m.regions) {
            ml[r as usize] += signed_volume(c.map(|i| m.vertices[i as usize])) / 1000.0;
        }
        ml
    };
    let before = volumes(&v);
    let clock = std::time::Instant::now();
    let r = remove_slivers(&mut v, target);
    println!("{r:?} in {:.2} s", clock.elapsed().as_secs_f64());
    let after = volumes(&v);
    for l in 1..8 {
        println!("label {l}: {:.4} -> {:.4} mL", before[l], after[l]);
    }
    println!("pinches after: {}", pinches(&v).len());
    if let Ok(path) = std::env::var("DUMP") {
        let mut out = String::new();
        for p in &v.vertices {
            out += &format!("v {} {} {}\n", p[0], p[1], p[2]);
        }
        for (c, r) in v.tets.iter().zip(&v.regions) {
            out += &format!("t {} {} {} {} {r}\n", c[0], c[1], c[2], c[3]);
        }
        std::fs::write(path, out).unwrap();
    }
}
