//! The generation stages' network work, against the reference pipeline's
//! PyTorch baseline (`../shared/bench/ref_pipeline.py`) in the same run
//! (`scripts/bench/bench-generate` sets up its venv). Prints times, evaluation
//! counts and ratios; asserts nothing.
//!
//! 1. Template evaluation, paper-preset network with random weights: the
//!    labels are decided by the baseline's analytic 7-ellipsoid stand-in
//!    while the network is run on exactly the points the scheme evaluates
//!    (as the baseline does), so both sides do the same work for the same
//!    geometry. Ours (32^3 refined twice, the template stage's default) and
//!    the 64^3 -> 128^3 variant, against a dense 128^3 grid of the same
//!    network and the baseline's coarse-to-fine loop.
//! 2. The same on the shipped small model, whose own occupancies decide:
//!    evaluations, time, and how many voxels differ from the dense grid.
//! 3. The vertex push: 20k points through the 5 Euler steps of the
//!    paper-preset flow network, against the baseline's flow stage, and as
//!    a share of the Linear-layer ceiling (ours and the baseline's), with
//!    glibc's default malloc settings and as the binary runs
//!    ([`chdmesh::ffi::torch_ops::keep_freed_memory`]).

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use chdmesh::base::anatomy::{CubeMapping, Diagnosis};
use chdmesh::diagnose;
use chdmesh::generate::flow::push_points;
use chdmesh::model::checkpoint;
use chdmesh::model::config::NetworkConfig;
use chdmesh::model::network::{layer_dims, Sdf4chd};
use chdmesh::model::samples::CHANNELS;
use chdmesh::model::template::{
    refine_coarse_to_fine, type_template_at, type_template_label_map, REFINE_MARGIN,
};
use tch::{nn, Device, Kind, Tensor};

/// The baseline's stand-in anatomy: centre and semi-axes in the cube.
const ELLIPSOIDS: [([f32; 3], [f32; 3]); CHANNELS] = [
    ([-0.30, -0.25, -0.20], [0.32, 0.28, 0.35]),
    ([0.32, -0.22, -0.18], [0.30, 0.26, 0.33]),
    ([-0.28, 0.35, 0.10], [0.25, 0.22, 0.24]),
    ([0.30, 0.35, 0.12], [0.26, 0.22, 0.25]),
    ([0.00, -0.10, 0.45], [0.20, 0.20, 0.30]),
    ([0.05, 0.40, -0.45], [0.22, 0.20, 0.28]),
    ([-0.05, -0.55, 0.30], [0.21, 0.24, 0.20]),
];

fn ellipsoid_occupancy(p: &[f32; 3]) -> [f32; CHANNELS] {
    std::array::from_fn(|c| {
        let (centre, axes) = ELLIPSOIDS[c];
        let d: f32 = (0..3).map(|a| ((p[a] - centre[a]) / axes[a]).powi(2)).sum();
        if d <= 1.0 {
            1.0
        } else {
            0.0
        }
    })
}

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn seconds<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let out = f();
    (out, t.elapsed().as_secs_f64())
}

/// Multiply-accumulates per point of an MLP with these layer shapes.
fn macs(layers: &[(i64, i64)]) -> f64 {
    layers.iter().map(|(a, b)| (a * b) as f64).sum()
}

/// GFLOP/s of `Linear(512, 512)` on 65536 rows, best of 5 (the baseline's ceiling shape).
fn linear_ceiling() -> f64 {
    tch::no_grad(|| {
        let vs = nn::VarStore::new(Device::Cpu);
        let lin = nn::linear(vs.root(), 512, 512, Default::default());
        let x = Tensor::randn([65536, 512], (Kind::Float, Device::Cpu));
        let mut best = f64::MAX;
        for i in 0..7 {
            let (_, t) = seconds(|| x.apply(&lin).sum(Kind::Float).double_value(&[]));
            if i >= 2 {
                best = best.min(t);
            }
        }
        2.0 * 65536.0 * 512.0 * 512.0 / best / 1e9
    })
}

fn baseline(python: &str, root: &str, threads: usize) -> Option<serde_json::Value> {
    let out = Command::new(python)
        .arg(format!("{root}/../shared/bench/ref_pipeline.py"))
        .args(["--threads", &threads.to_string(), "--skip", "train"])
        .output();
    match out {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).ok(),
        Ok(o) => {
            println!("baseline failed: {}", String::from_utf8_lossy(&o.stderr));
            None
        }
        Err(e) => {
            println!("baseline not run ({python}: {e}); run scripts/bench/bench-generate");
            None
        }
    }
}

fn get(v: &Option<serde_json::Value>, path: &[&str]) -> f64 {
    let mut cur = v.as_ref();
    for k in path {
        cur = cur.and_then(|c| c.get(*k));
    }
    cur.and_then(|c| c.as_f64()).unwrap_or(f64::NAN)
}

fn paper_template(base: &Option<serde_json::Value>) {
    let cfg = NetworkConfig::paper();
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Sdf4chd::new(&vs.root(), &cfg).expect("paper network");
    let diagnosis: Diagnosis = "VSD+ToF".parse().expect("type");
    let mapping = CubeMapping {
        center_mm: [0.0; 3],
        half_extent_mm: 80.0,
    };
    let dec_macs = macs(&layer_dims(
        cfg.decoder_input_dim(),
        cfg.width,
        cfg.type_mlp_layers,
        CHANNELS as i64,
    ));
    type_template_at(&net, &diagnosis, &[[0.0; 3]; 4096]); // warm-up
                                                           // The dense grid: every voxel centre of 128^3 over the cube.
    let centre = |i: usize| (i as f32 + 0.5) / 128.0 * 2.0 - 1.0;
    let grid: Vec<[f32; 3]> = (0..128usize.pow(3))
        .map(|v| [centre(v % 128), centre((v / 128) % 128), centre(v / 16384)])
        .collect();
    let (dense, t_dense) = seconds(|| type_template_at(&net, &diagnosis, &grid).len());
    println!(
        "\n== template evaluation, paper preset (random weights; ellipsoid stand-in decides) =="
    );
    println!(
        "dense 128^3:            {dense:>8} evaluations  {t_dense:7.2} s  ({:.0} GFLOP/s)",
        2.0 * dec_macs * dense as f64 / t_dense / 1e9
    );
    for (coarse, levels) in [(32, 2), (64, 1)] {
        let mut run = |p: &[[f32; 3]]| {
            type_template_at(&net, &diagnosis, p);
            p.iter().map(ellipsoid_occupancy).collect()
        };
        let (r, t) =
            seconds(|| refine_coarse_to_fine(&mut run, &mapping, coarse, levels, REFINE_MARGIN));
        println!(
            "ours {coarse}^3 x{levels} refinements: {:>8} evaluations  {t:7.2} s  = {:.1} % of dense evaluations, {:.1}x faster than dense",
            r.evaluations,
            100.0 * r.evaluations as f64 / dense as f64,
            t_dense / t
        );
        if (coarse, levels) == (32, 2) {
            let (be, bt) = (
                get(base, &["template_eval", "total_evals"]),
                get(base, &["template_eval", "t_total"]),
            );
            println!(
                "baseline 64^3 -> 128^3 (PyTorch): {be:>8.0} evaluations  {bt:7.2} s  ({:.1} % of dense); ours is {:.2}x faster (target >= 2.5x)",
                100.0 * be / dense as f64,
                bt / t
            );
            println!(
                "baseline dense 128^3 (PyTorch):   {:7.2} s",
                get(base, &["template_eval", "t_dense128"])
            );
        }
    }
}

fn shipped_template(root: &str) {
    let model = match checkpoint::load(&Path::new(root).join("models/default-model")) {
        Ok(m) => m,
        Err(e) => return println!("shipped model not loaded: {e}"),
    };
    let mapping = &model.config.mapping;
    println!("\n== template evaluation, shipped small model (its own occupancies decide) ==");
    println!("type       dense 128^3 s | coarse x levels, margin: evaluations (% of dense), s, voxels != dense, diagnosis dense/ours");
    for t in [
        "Normal", "ASD", "VSD", "VSD+ToF", "VSD+TGA", "VSD+DORV", "VSD+PuA",
    ] {
        let d: Diagnosis = t.parse().expect("type");
        let (mut dense, t_dense) =
            seconds(|| type_template_label_map(&model.model, mapping, &d, 128));
        println!("{t:<10} {t_dense:7.2}");
        diagnose::keep_largest_components(&mut dense);
        let dense_dx = diagnose::analyse(&dense, diagnose::DEFAULT_MIN_CONTACT_MM2).diagnosis;
        for (coarse, levels, margin) in [
            (32, 2, REFINE_MARGIN),
            (32, 2, 0.25),
            (32, 2, 0.05),
            (32, 2, 0.0),
            (64, 1, REFINE_MARGIN),
        ] {
            let mut run = |p: &[[f32; 3]]| type_template_at(&model.model, &d, p);
            let (r, secs) =
                seconds(|| refine_coarse_to_fine(&mut run, mapping, coarse, levels, margin));
            let mut ours = r.map;
            diagnose::keep_largest_components(&mut ours);
            let differ = ours
                .data
                .iter()
                .zip(&dense.data)
                .filter(|(a, b)| a != b)
                .count();
            let dx = diagnose::analyse(&ours, diagnose::DEFAULT_MIN_CONTACT_MM2).diagnosis;
            println!(
                "             {coarse}^3 x{levels}, {margin:.2}: {:>7} ({:4.1} %) {secs:5.2} s {differ:>6}  {dense_dx}/{dx}",
                r.evaluations,
                100.0 * r.evaluations as f64 / (128.0f64).powi(3)
            );
        }
    }
}

fn vertex_push(base: &Option<serde_json::Value>, ceiling: f64, allocator: &str) {
    let cfg = NetworkConfig::paper();
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Sdf4chd::new(&vs.root(), &cfg).expect("paper network");
    let r = cfg.latent_res;
    let z = Tensor::randn([1, cfg.z_s_dim, r, r, r], (Kind::Float, Device::Cpu)) * 0.1;
    // 20k points spread over the cube (mm), pushed by the flow stage itself.
    let mapping = CubeMapping {
        center_mm: [0.0; 3],
        half_extent_mm: 80.0,
    };
    let u = Vec::<f32>::try_from(Tensor::rand([20_000 * 3], (Kind::Float, Device::Cpu)))
        .expect("points");
    let points: Vec<[f64; 3]> = u
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]].map(|x| (x as f64 * 2.0 - 1.0) * 80.0))
        .collect();
    let d_macs = macs(&layer_dims(cfg.z_s_dim, cfg.width, cfg.flow_mlp_layers, 3));
    let gflop = 2.0 * d_macs * 5.0 * points.len() as f64 / 1e9;
    // An untrained flow may push beyond the cube's reach: an error after the
    // whole push, which is what is timed.
    let _ = push_points(&net, &mapping, &z, &points[..1000]); // warm-up
    let times: Vec<f64> = (0..5)
        .map(|_| seconds(|| push_points(&net, &mapping, &z, &points).map_or(0, |v| v.len())).1)
        .collect();
    let ours = median(times);
    let theirs = get(base, &["flow", "t_20k"]);
    let their_ceiling = get(base, &["peak", "linear65536x512x512_gflops"]);
    println!(
        "\n== vertex push: 20k points, 5 Euler steps, paper-preset flow network; {allocator} =="
    );
    println!(
        "ours {ours:.3} s ({:.0} GFLOP/s); baseline {theirs:.3} s; ratio {:.2}x (target >= 1.2x)",
        gflop / ours,
        theirs / ours
    );
    println!(
        "Linear(512,512) x 65536 ceiling: ours {ceiling:.0} GFLOP/s, baseline's {their_ceiling:.0}; push at {:.0} % of the baseline's ceiling (target >= 85 %), {:.0} % of ours",
        100.0 * gflop / ours / their_ceiling,
        100.0 * gflop / ours / ceiling
    );
}

fn main() {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    tch::set_num_threads(threads as i32);
    let root = env!("CARGO_MANIFEST_DIR");
    let python =
        std::env::var("BENCH_PYTHON").unwrap_or_else(|_| format!("{root}/.venv-bench/bin/python"));
    println!("{threads} threads");
    if std::env::var("BENCH_SHIPPED_ONLY").is_ok() {
        chdmesh::ffi::torch_ops::keep_freed_memory();
        return shipped_template(root);
    }
    let base = baseline(&python, root, threads);
    let ceiling = linear_ceiling();
    vertex_push(&base, ceiling, "glibc's default malloc settings");
    chdmesh::ffi::torch_ops::keep_freed_memory();
    vertex_push(
        &base,
        ceiling,
        "freed memory kept (as the chdmesh binary runs)",
    );
    paper_template(&base);
    shipped_template(root);
}
