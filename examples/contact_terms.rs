//! Diagnostic: a trained model's contact terms (see `model::contacts`) and
//! occupancy error of the type path, per training subject.
//!
//! `cargo run --release --example contact_terms -- MODEL DATA [POINTS]`
use std::path::Path;

use chdmesh::model::checkpoint;
use chdmesh::model::contacts::{contact_terms, mask_tensors, CONTACT_PROBE_MM};
use chdmesh::model::samples::sample_points;
use chdmesh::model::train;
use rand::SeedableRng;
use tch::{Kind, Tensor};

fn main() -> chdmesh::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let model = checkpoint::load(Path::new(&args[1]))?;
    let data = Path::new(&args[2]);
    let n: usize = args.get(3).map_or(4096, |s| s.parse().unwrap());
    let cohort = train::load_cohort(data, &data.join(".cache"), false)?;
    let h = CONTACT_PROBE_MM / cohort.mapping.half_extent_mm;
    println!("subject\ttype\tseparated\ttouching\tocc_s0");
    let (mut ts, mut tt, mut to) = (0.0, 0.0, 0.0);
    for (i, s) in cohort.subjects.iter().enumerate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let (pts, occ) = sample_points(&s.samples, &cohort.mapping, n, &mut rng);
        let p = Tensor::from_slice(&pts.iter().flatten().copied().collect::<Vec<f32>>())
            .view([1, n as i64, 3]);
        let occ = Tensor::from_slice(&occ.iter().flatten().copied().collect::<Vec<f32>>())
            .view([1, n as i64, 7]);
        let z = model.z_s.get(i as i64).unsqueeze(0);
        let d = Tensor::from_slice(&s.diagnosis.vector()).view([1, 6]);
        let (sep, touch, o) = tch::no_grad(|| {
            let p_t = model.model.flow(&p, &z, true).tanh();
            let (sm, tm) = mask_tensors(&[&s.contacts]);
            let (a, b) = contact_terms(&model.model, &p_t, &d, &sm, &tm, h);
            let s0 = model.model.type_template(&p_t, &d);
            (
                a.double_value(&[]),
                b.double_value(&[]),
                (s0 - occ).square().mean(Kind::Float).double_value(&[]),
            )
        });
        ts += sep;
        tt += touch;
        to += o;
        println!("{}\t{}\t{sep:.5}\t{touch:.5}\t{o:.5}", s.name, s.diagnosis);
    }
    let m = cohort.subjects.len() as f64;
    println!("mean\t-\t{:.5}\t{:.5}\t{:.5}", ts / m, tt / m, to / m);
    Ok(())
}
