//! One SDF4CHD training step (forward, the reference's loss, backward, Adam)
//! on the small and the paper preset, against the same network and batch in
//! PyTorch in the same run (`scripts/bench/bench-train` sets up the PyTorch side).
//! Prints seconds per step and the ratio; asserts nothing.

use std::process::Command;
use std::time::Instant;

use chdmesh::model::config::NetworkConfig;
use chdmesh::model::network::Sdf4chd;
use tch::{nn, nn::OptimizerConfig, Device, Kind, Tensor};

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Median seconds per training step of `cfg` on `batch` shapes of `points` points.
fn step_time(cfg: &NetworkConfig, batch: i64, points: i64, steps: usize) -> f64 {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Sdf4chd::new(&vs.root(), cfg).expect("network");
    let r = cfg.latent_res;
    let z_s = vs.root().var(
        "z_s",
        &[batch, cfg.z_s_dim, r, r, r],
        nn::Init::Randn {
            mean: 0.0,
            stdev: 0.01,
        },
    );
    let z_ds = vs.root().var(
        "z_ds",
        &[batch, cfg.z_s_dim, r, r, r],
        nn::Init::Randn {
            mean: 0.0,
            stdev: 0.01,
        },
    );
    let mut opt = nn::Adam {
        beta1: 0.5,
        beta2: 0.999,
        wd: 0.0,
        eps: 1e-8,
        amsgrad: false,
    }
    .build(&vs, 1e-4)
    .expect("adam");
    let p = Tensor::rand([batch, points, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let occ = Tensor::rand([batch, points, cfg.out_dim], (Kind::Float, Device::Cpu)).round();
    let d = Tensor::rand([batch, 6], (Kind::Float, Device::Cpu)).round();
    let mut times = Vec::new();
    for i in 0..steps + 1 {
        let t = Instant::now();
        let (s0, s1) = net.forward(&p, &d, &z_s, &z_ds);
        let loss = (&s1 - &occ).square().mean(Kind::Float) * 2.0
            + (&s0 - &occ).square().mean(Kind::Float) * 2.0
            + (z_s.square().mean(Kind::Float) + z_ds.square().mean(Kind::Float)) * 0.01
            + net.lipschitz_bound() * 1e-8;
        opt.zero_grad();
        loss.backward();
        opt.step();
        if i > 0 {
            times.push(t.elapsed().as_secs_f64()); // the first step warms up
        }
    }
    median(times)
}

fn main() {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()) as i32;
    tch::set_num_threads(threads);
    chdmesh::ffi::torch_ops::keep_freed_memory(); // as the chdmesh binary runs
    let root = env!("CARGO_MANIFEST_DIR");
    let python =
        std::env::var("BENCH_PYTHON").unwrap_or_else(|_| format!("{root}/.venv-bench/bin/python"));
    for (cfg, batch, points, steps) in [
        (NetworkConfig::small(), 4, 4096, 5),
        (NetworkConfig::paper(), 4, 4096, 2),
    ] {
        let ours = step_time(&cfg, batch, points, steps);
        println!("chdmesh (tch) {} preset, {batch} x {points} points, {threads} threads: {ours:.3} s/step", cfg.preset);
        let out = Command::new(&python)
            .arg(format!("{root}/scripts/bench/bench_train_ref.py"))
            .args([
                "--width",
                &cfg.width.to_string(),
                "--hidden",
                &cfg.type_mlp_layers.to_string(),
            ])
            .args([
                "--batch",
                &batch.to_string(),
                "--points",
                &points.to_string(),
                "--steps",
                &steps.to_string(),
            ])
            .args(["--threads", &threads.to_string()])
            .output();
        match out {
            Ok(o) if o.status.success() => {
                let theirs: f64 = String::from_utf8_lossy(&o.stdout)
                    .trim()
                    .parse()
                    .unwrap_or(f64::NAN);
                println!("PyTorch same network and batch:                    {theirs:.3} s/step");
                println!(
                    "ratio (PyTorch time / ours): {:.2}x  (target >= 1.0)",
                    theirs / ours
                );
            }
            Ok(o) => println!(
                "PyTorch baseline failed: {}",
                String::from_utf8_lossy(&o.stderr)
            ),
            Err(e) => {
                println!("PyTorch baseline not run ({python}: {e}); run scripts/bench/bench-train")
            }
        }
    }
}
