//! Diagnostic: the type templates' diagnosis when the background cut-off
//! of the label rule (every channel below T) is lowered from 0.5. If the
//! defects appear at lower T, the template holds them as low-occupancy gaps
//! (all channels below 0.5) rather than as contacts.
//!
//! `cargo run --release --example template_threshold -- MODEL SIZE TYPE..`
use std::path::Path;

use chdmesh::base::anatomy::Diagnosis;
use chdmesh::diagnose::{analyse, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::LabelMap;
use chdmesh::model::checkpoint;
use chdmesh::model::template::{cube_grid, type_template_grid};

fn main() -> chdmesh::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let model = checkpoint::load(Path::new(&args[1]))?;
    let size: usize = args[2].parse().unwrap();
    let mapping = model.config.mapping;
    let (dims, affine) = cube_grid(&mapping, size);
    println!("type\tT=0.5\tT=0.4\tT=0.3\tT=0.2");
    for t in &args[3..] {
        let d: Diagnosis = t.parse()?;
        let occ = type_template_grid(&model.model, &d, dims, &affine, &mapping);
        let mut row = vec![t.clone()];
        for thr in [0.5f32, 0.4, 0.3, 0.2] {
            let mut map = LabelMap::new(dims, affine);
            for (v, l) in map.data.iter_mut().enumerate() {
                let mut best = 0;
                for c in 1..occ.len() {
                    if occ[c][v] > occ[best][v] {
                        best = c;
                    }
                }
                *l = if occ[best][v] < thr {
                    0
                } else {
                    best as u8 + 1
                };
            }
            row.push(analyse(&map, DEFAULT_MIN_CONTACT_MM2).diagnosis.to_string());
        }
        println!("{}", row.join("\t"));
    }
    Ok(())
}
