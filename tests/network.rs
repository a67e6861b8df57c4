//! Tests of the SDF4CHD networks (CPU): encodings, grid lookup, Lipschitz
//! layers, flow, activation, parameter counts, shapes, determinism, timing.

use chdmesh::model::config::NetworkConfig;
use chdmesh::model::network::{
    instance_norm, leaky_relu, output_activation, parameter_count, positional_encoding,
    sample_grid, LipLinear, Sdf4chd, SHAPE_PATH, TYPE_PATH,
};
use tch::{nn, Device, Kind, Tensor};

use crate::util::torch_rng;

fn vec_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

fn test_config() -> NetworkConfig {
    NetworkConfig {
        width: 48,
        type_mlp_layers: 2,
        flow_mlp_layers: 2,
        correction_mlp_layers: 2,
        ..NetworkConfig::small()
    }
}

/// Parameters of an MLP in -> w, hidden x (w -> w), w -> out, with biases.
fn mlp_params(in_dim: usize, w: usize, hidden: usize, out: usize) -> usize {
    (in_dim * w + w) + hidden * (w * w + w) + (w * out + out)
}

#[test]
fn presets_and_validation() {
    let _rng = torch_rng();
    assert_eq!(
        NetworkConfig::from_preset("paper").unwrap(),
        NetworkConfig::paper()
    );
    assert_eq!(
        NetworkConfig::from_preset("small").unwrap(),
        NetworkConfig::small()
    );
    // The Table 4 ablation: the small/paper networks with one displacement step of size 1.
    for (name, base) in [
        ("small-displacement", NetworkConfig::small()),
        ("paper-displacement", NetworkConfig::paper()),
    ] {
        let d = NetworkConfig::from_preset(name).unwrap();
        assert_eq!(
            (d.euler_steps, d.step_size, d.preset.as_str()),
            (1, 1.0, name)
        );
        assert_eq!(
            NetworkConfig {
                preset: base.preset.clone(),
                euler_steps: 5,
                step_size: 0.2,
                ..d
            },
            base
        );
    }
    let err = NetworkConfig::from_preset("huge").unwrap_err().to_string();
    assert!(err.contains("paper") && err.contains("small"), "{err}");
    let p = NetworkConfig::paper();
    assert_eq!(
        (
            p.out_dim,
            p.type_dim,
            p.z_t_dim,
            p.z_s_dim,
            p.latent_res,
            p.width
        ),
        (7, 6, 32, 27, 4, 512)
    );
    assert_eq!(
        (
            p.type_mlp_layers,
            p.flow_mlp_layers,
            p.correction_mlp_layers
        ),
        (6, 6, 6)
    );
    assert_eq!(
        (p.pe_type_freqs, p.pe_flow_freqs, p.euler_steps, p.step_size),
        (6, 4, 5, 0.2)
    );
    assert!(p.instance_norm && p.lipschitz);
    p.validate().unwrap();
    NetworkConfig::small().validate().unwrap();
    assert!(NetworkConfig {
        z_s_dim: 32,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(NetworkConfig {
        pe_flow_freqs: 5,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(NetworkConfig {
        pe_flow_freqs: 5,
        z_s_dim: 33,
        ..p.clone()
    }
    .validate()
    .is_ok());
    assert!(NetworkConfig {
        width: 0,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(NetworkConfig {
        euler_steps: 0,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(NetworkConfig {
        step_size: -0.1,
        ..p.clone()
    }
    .validate()
    .is_err());
    assert!(NetworkConfig {
        out_dim: 5,
        ..p.clone()
    }
    .validate()
    .is_err());
    let json = serde_json::to_string(&p).unwrap();
    assert_eq!(serde_json::from_str::<NetworkConfig>(&json).unwrap(), p);
}

#[test]
fn positional_encoding_sizes_values_and_positivity() {
    let _rng = torch_rng();
    let x = Tensor::rand([5, 7, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    assert_eq!(positional_encoding(&x, 6).size(), [5, 7, 39]);
    assert_eq!(positional_encoding(&x, 4).size(), [5, 7, 27]);
    assert!(positional_encoding(&x, 6).min().double_value(&[]) >= 0.01 - 1e-6);
    // Exact values at one point, L = 2: [x, sin x, cos x, sin 2x, cos 2x] * 2 + 2.01.
    let p = [0.5f64, -0.25, 1.0];
    let got = vec_f64(&positional_encoding(
        &Tensor::from_slice(&[0.5f32, -0.25, 1.0]).view([1, 3]),
        2,
    ));
    let mut want = p.to_vec();
    for k in 0..2 {
        let f = 2f64.powi(k);
        want.extend(p.iter().map(|v| (f * v).sin()));
        want.extend(p.iter().map(|v| (f * v).cos()));
    }
    assert_eq!(got.len(), 15);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - (w * 2.0 + 2.01)).abs() < 1e-6, "{got:?} vs {want:?}");
    }
    // The corners hit the extremes of the map: x = -1 -> 0.01, x = 1 -> 4.01.
    let c = vec_f64(&positional_encoding(
        &Tensor::from_slice(&[-1f32, 1.0, 0.0]).view([1, 3]),
        0,
    ));
    assert!((c[0] - 0.01).abs() < 1e-6 && (c[1] - 4.01).abs() < 1e-6 && (c[2] - 2.01).abs() < 1e-6);
}

/// Trilinear interpolation of `g` `[C, D, H, W]` at `(x, y, z)`,
/// align_corners with border clamping; x runs along W, z along D.
fn trilinear(g: &[f64], dims: [usize; 4], p: [f64; 3]) -> Vec<f64> {
    let [c, d, h, w] = dims;
    let idx = |v: f64, n: usize| ((v + 1.0) / 2.0 * (n - 1) as f64).clamp(0.0, (n - 1) as f64);
    let (fx, fy, fz) = (idx(p[0], w), idx(p[1], h), idx(p[2], d));
    let (x0, y0, z0) = (
        fx.floor() as usize,
        fy.floor() as usize,
        fz.floor() as usize,
    );
    let (x1, y1, z1) = (
        (x0 + 1).min(w - 1),
        (y0 + 1).min(h - 1),
        (z0 + 1).min(d - 1),
    );
    let (tx, ty, tz) = (fx - x0 as f64, fy - y0 as f64, fz - z0 as f64);
    let at = |ch: usize, z: usize, y: usize, x: usize| g[((ch * d + z) * h + y) * w + x];
    (0..c)
        .map(|ch| {
            let mut s = 0.0;
            for (z, wz) in [(z0, 1.0 - tz), (z1, tz)] {
                for (y, wy) in [(y0, 1.0 - ty), (y1, ty)] {
                    for (x, wx) in [(x0, 1.0 - tx), (x1, tx)] {
                        s += wz * wy * wx * at(ch, z, y, x);
                    }
                }
            }
            s
        })
        .collect()
}

#[test]
fn grid_sampling_matches_hand_trilinear() {
    let _rng = torch_rng();
    tch::manual_seed(3);
    // Unequal axis lengths so that any axis mix-up shows.
    let dims = [2usize, 3, 4, 5];
    let (b, n) = (2i64, 300i64);
    let grid = Tensor::randn([b, 2, 3, 4, 5], (Kind::Float, Device::Cpu));
    // Points inside and outside the cube (border clamping), plus the 8 corners.
    let mut pts = Tensor::rand([b, n, 3], (Kind::Float, Device::Cpu)) * 3.0 - 1.5;
    let corners: Vec<f32> = (0..8)
        .flat_map(|i| (0..3).map(move |a| if (i >> a) & 1 == 1 { 1.0 } else { -1.0 }))
        .collect();
    let corners = Tensor::from_slice(&corners)
        .view([1, 8, 3])
        .expand([b, 8, 3], false);
    pts = Tensor::cat(&[pts, corners], 1);
    let out = sample_grid(&grid, &pts);
    assert_eq!(out.size(), [b, n + 8, 2]);
    for bi in 0..b {
        let g = vec_f64(&grid.get(bi));
        let p = vec_f64(&pts.get(bi));
        let o = vec_f64(&out.get(bi));
        for i in 0..(n + 8) as usize {
            let want = trilinear(&g, dims, [p[3 * i], p[3 * i + 1], p[3 * i + 2]]);
            for ch in 0..2 {
                assert!(
                    (o[2 * i + ch] - want[ch]).abs() < 1e-5,
                    "batch {bi} point {i} ch {ch}"
                );
            }
        }
        // p = (±1, ±1, ±1) returns the corner node values exactly.
        let at = |ch: usize, z: usize, y: usize, x: usize| g[((ch * 3 + z) * 4 + y) * 5 + x];
        for k in 0..8usize {
            let (x, y, z) = (
                if k & 1 == 1 { 4 } else { 0 },
                if k & 2 == 2 { 3 } else { 0 },
                if k & 4 == 4 { 2 } else { 0 },
            );
            let i = n as usize + k;
            for ch in 0..2 {
                assert!((o[2 * i + ch] - at(ch, z, y, x)).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn grid_sampling_axis_order() {
    let _rng = torch_rng();
    // A grid that varies only along W (its last axis) = its node index.
    let w = Tensor::arange(4, (Kind::Float, Device::Cpu))
        .view([1, 1, 1, 1, 4])
        .expand([1, 1, 4, 4, 4], false);
    let grid = w.contiguous();
    let pts = Tensor::from_slice(&[
        -1f32, 0.3, -0.7, // x = -1 -> node 0
        1.0, 0.3, -0.7, // x = 1 -> node 3
        0.0, -0.9, 0.8, // x = 0 -> 1.5, whatever y, z
        0.0, 0.9, -0.8, //
        2.0, 0.0, 0.0, // clamped: node 3
        -5.0, 0.0, 0.0, // clamped: node 0
    ])
    .view([1, 6, 3]);
    let got = vec_f64(&sample_grid(&grid, &pts));
    let want = [0.0, 3.0, 1.5, 1.5, 3.0, 0.0];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?}");
    }
    // Moving along components 1 and 2 changes nothing.
    let p = Tensor::rand([1, 50, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let q = Tensor::cat(
        &[
            p.narrow(2, 0, 1),
            Tensor::rand([1, 50, 2], (Kind::Float, Device::Cpu)),
        ],
        2,
    );
    assert!(max_abs_diff(&sample_grid(&grid, &p), &sample_grid(&grid, &q)) < 1e-6);
}

#[test]
fn instance_norm_per_channel() {
    let _rng = torch_rng();
    let z = Tensor::randn([2, 3, 4, 4, 4], (Kind::Float, Device::Cpu)) * 5.0 + 2.0;
    let n = instance_norm(&z);
    let mean = n.mean_dim(&[2i64, 3, 4][..], false, Kind::Float);
    let var = n.var_correction(&[2i64, 3, 4][..], 0, false);
    assert!(mean.abs().max().double_value(&[]) < 1e-5);
    assert!((var - 1.0).abs().max().double_value(&[]) < 1e-4);
}

#[test]
fn lip_linear_bound_and_loose_equivalence() {
    let _rng = torch_rng();
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let layer = LipLinear::new(&(vs.root() / "lip"), 16, 8, true);
    let c = layer.c.as_ref().unwrap();
    // c starts at the largest row abs-sum of W.
    let max_rowsum = layer.ws.abs().sum_dim_intlist(1, false, Kind::Float).max();
    assert!(max_abs_diff(c, &max_rowsum) < 1e-6);
    let x = Tensor::randn([256, 16], (Kind::Float, Device::Cpu));
    let y = Tensor::randn([256, 16], (Kind::Float, Device::Cpu));
    // Loose bound (softplus(c) > c >= every row sum): a plain linear layer.
    assert!(max_abs_diff(&layer.forward(&x), &x.linear(&layer.ws, Some(&layer.bs))) < 1e-6);
    // Tight bounds: every row of W' has abs-sum <= softplus(c), and the
    // layer is softplus(c)-Lipschitz in the infinity norm.
    for cv in [2.0, 0.5, -1.0] {
        tch::no_grad(|| {
            let _ = c.shallow_clone().fill_(cv);
        });
        let sp = (1.0 + f64::exp(cv)).ln();
        let rows = vec_f64(
            &layer
                .effective_weight()
                .abs()
                .sum_dim_intlist(1, false, Kind::Float),
        );
        let orig = vec_f64(&layer.ws.abs().sum_dim_intlist(1, false, Kind::Float));
        for (r, o) in rows.iter().zip(&orig) {
            assert!(
                *r <= sp + 1e-5 && (*r - o.min(sp)).abs() < 1e-5,
                "row {r} orig {o} bound {sp}"
            );
        }
        let lhs = (layer.forward(&x) - layer.forward(&y))
            .abs()
            .amax(&[1i64][..], false);
        let rhs = (&x - &y).abs().amax(&[1i64][..], false) * sp;
        assert!((lhs - rhs).max().double_value(&[]) <= 1e-5);
    }
}

#[test]
fn inverse_flow_undoes_forward_flow_to_euler_error() {
    let _rng = torch_rng();
    tch::manual_seed(5);
    let vs = nn::VarStore::new(Device::Cpu);
    let model = Sdf4chd::new(&vs.root(), &test_config()).unwrap();
    let p = Tensor::rand([2, 500, 3], (Kind::Float, Device::Cpu)) * 1.6 - 0.8;
    let z = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
    let mut errs = Vec::new();
    tch::no_grad(|| {
        for (steps, h) in [(5, 0.2), (10, 0.1), (20, 0.05)] {
            let fwd = model.flow_with(&p, &z, false, steps, h);
            let back = model.flow_with(&fwd, &z, true, steps, h);
            let moved = (&fwd - &p).abs().mean(Kind::Float).double_value(&[]);
            let err = (&back - &p).abs().mean(Kind::Float).double_value(&[]);
            eprintln!("flow steps {steps} h {h}: mean displacement {moved:.4}, round-trip error {err:.2e}");
            assert!(
                moved > 10.0 * err,
                "the flow must move points more than its round-trip error"
            );
            errs.push(err);
        }
    });
    // Global round-trip error is O(h): halving h (doubling steps) about halves it.
    assert!(
        errs[1] < 0.7 * errs[0] && errs[2] < 0.7 * errs[1],
        "{errs:?}"
    );
    // The configured flow is flow_with(5, 0.2).
    let a = model.flow(&p, &z, true);
    let b = model.flow_with(&p, &z, true, 5, 0.2);
    assert!(max_abs_diff(&a, &b) == 0.0);
}

#[test]
fn output_activation_values() {
    let _rng = torch_rng();
    let x = Tensor::from_slice(&[-2.0f32, -0.5, 0.0, 0.25, 1.0, 0.99 / 0.95, 2.0, 10.0]);
    let got = vec_f64(&output_activation(&x));
    let want = [-0.1, -0.025, 0.0, 0.25, 1.0, 0.99 / 0.95, 1.09, 1.49];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?}");
    }
}

#[test]
fn paper_parameter_count_and_forward_shapes() {
    let _rng = torch_rng();
    tch::manual_seed(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let model = Sdf4chd::new(&vs.root(), &NetworkConfig::paper()).unwrap();
    let type_encoder = mlp_params(6, 512, 6, 32);
    let type_decoder = mlp_params(39 + 32, 512, 6, 7) + 8; // + one c per layer
    let flow = mlp_params(27, 512, 6, 3);
    let correction = mlp_params(27, 512, 6, 1);
    let total = type_encoder + type_decoder + flow + correction;
    assert_eq!(total, 6_394_931);
    assert_eq!(parameter_count(&vs), total);
    assert_eq!(model.parameter_count(), total);
    let type_count: usize = model.type_parameters().iter().map(|t| t.numel()).sum();
    let shape_count: usize = model.shape_parameters().iter().map(|t| t.numel()).sum();
    assert_eq!(
        (type_count, shape_count),
        (type_encoder + type_decoder, flow + correction)
    );
    // The VarStore sub-paths separate the two groups.
    let vars = vs.variables();
    let under = |prefix: &str| -> usize {
        vars.iter()
            .filter(|(k, _)| k.starts_with(&format!("{prefix}.")))
            .map(|(_, t)| t.numel())
            .sum()
    };
    assert_eq!(
        (under(TYPE_PATH), under(SHAPE_PATH)),
        (type_count, shape_count)
    );
    eprintln!("paper preset: {total} parameters (type {type_count}, shape {shape_count})");

    let p = Tensor::rand([2, 100, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let d = Tensor::from_slice(&[0f32, 1., 0., 0., 1., 0., 0., 0., 0., 0., 0., 0.]).view([2, 6]);
    let z_s = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
    let z_ds = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
    let (s0, s1) = model.forward(&p, &d, &z_s, &z_ds);
    assert_eq!(s0.size(), [2, 100, 7]);
    assert_eq!(s1.size(), [2, 100, 7]);
    assert_eq!(model.type_template(&p, &d).size(), [2, 100, 7]);
    assert_eq!(model.flow(&p, &z_s, true).size(), [2, 100, 3]);
    let bound = model.lipschitz_bound();
    assert_eq!(bound.size(), Vec::<i64>::new());
    assert!(bound.double_value(&[]) > 1.0 && bound.double_value(&[]).is_finite());
    // The forward pass is the composition described in the reference.
    let p_t = model.flow(&p, &z_s, true).tanh();
    let raw0 = model
        .type_decoder
        .forward(&p_t, &model.type_encoder.as_ref().unwrap().forward(&d));
    let ds = model
        .correction
        .as_ref()
        .unwrap()
        .forward(&p, &model.prepare_grid(&z_ds));
    assert_eq!(ds.size(), [2, 100, 1]);
    assert!(max_abs_diff(&s0, &output_activation(&raw0)) < 1e-6);
    assert!(max_abs_diff(&s1, &output_activation(&(&raw0 + &ds))) < 1e-6);
}

#[test]
fn initialisation_and_variable_names() {
    let _rng = torch_rng();
    tch::manual_seed(9);
    let vs = nn::VarStore::new(Device::Cpu);
    let _model = Sdf4chd::new(&vs.root(), &NetworkConfig::paper()).unwrap();
    let vars = vs.variables();
    let max_abs = |name: &str| vars[name].abs().max().double_value(&[]);
    // Flow and correction: PyTorch's default, U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    for (name, fan_in) in [
        ("shape.flow.l0", 27.0f64),
        ("shape.flow.l3", 512.0),
        ("shape.correction.l7", 512.0),
    ] {
        let bound = 1.0 / fan_in.sqrt();
        // (The correction's output layer has a single, random bias.)
        let parts: &[&str] = if name.ends_with("l7") {
            &["weight"]
        } else {
            &["weight", "bias"]
        };
        for part in parts {
            let m = max_abs(&format!("{name}.{part}"));
            assert!(
                m <= bound && m > 0.8 * bound,
                "{name}.{part}: {m} vs {bound}"
            );
        }
    }
    // Type networks: Xavier-uniform weights, zero biases.
    for (name, fan_in, fan_out) in [
        ("type.encoder.l0", 6.0f64, 512.0),
        ("type.encoder.l7", 512.0, 32.0),
        ("type.decoder.l0", 71.0, 512.0),
        ("type.decoder.l7", 512.0, 7.0),
    ] {
        let bound = (6.0 / (fan_in + fan_out)).sqrt();
        let m = max_abs(&format!("{name}.weight"));
        assert!(m <= bound && m > 0.9 * bound, "{name}: {m} vs {bound}");
        assert_eq!(max_abs(&format!("{name}.bias")), 0.0);
    }
    let c = vars["type.decoder.l0.c"].double_value(&[]);
    let rows = vars["type.decoder.l0.weight"]
        .abs()
        .sum_dim_intlist(1, false, Kind::Float);
    assert!((c - rows.max().double_value(&[])).abs() < 1e-5);
    assert_eq!(vars.keys().filter(|k| k.ends_with(".c")).count(), 8);
}

#[test]
fn small_preset_count_and_timing() {
    let _rng = torch_rng();
    tch::manual_seed(2);
    let cfg = NetworkConfig::small();
    let vs = nn::VarStore::new(Device::Cpu);
    let model = Sdf4chd::new(&vs.root(), &cfg).unwrap();
    let w = cfg.width as usize;
    let h = cfg.type_mlp_layers as usize;
    let total = mlp_params(6, w, h, 32)
        + mlp_params(71, w, h, 7)
        + (h + 2)
        + mlp_params(27, w, h, 3)
        + mlp_params(27, w, h, 1);
    assert_eq!(parameter_count(&vs), total);
    assert_eq!(total, 287_025);
    eprintln!("small preset: {total} parameters");

    let (b, n) = (4, 4096);
    let p = Tensor::rand([b, n, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let occ = Tensor::rand([b, n, 7], (Kind::Float, Device::Cpu));
    let d = Tensor::zeros([b, 6], (Kind::Float, Device::Cpu));
    let z_s = Tensor::randn([b, 27, 4, 4, 4], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let z_ds = Tensor::randn([b, 27, 4, 4, 4], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let step = || {
        let (s0, s1) = model.forward(&p, &d, &z_s, &z_ds);
        let loss = (s1 - &occ).square().mean(Kind::Float) * 2.0
            + (s0 - &occ).square().mean(Kind::Float) * 2.0
            + model.lipschitz_bound() * 1e-8;
        loss.backward();
    };
    step(); // warm-up
    let reps = 3;
    let t0 = std::time::Instant::now();
    for _ in 0..reps {
        step();
    }
    let dt = t0.elapsed().as_secs_f64() / reps as f64;
    eprintln!(
        "small preset forward+backward, {b} x {n} points, {} threads: {dt:.3} s",
        tch::get_num_threads()
    );
    assert!(z_s.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    assert!(z_ds.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    for t in model
        .type_parameters()
        .iter()
        .chain(model.shape_parameters().iter())
    {
        assert!(
            t.grad().defined(),
            "every network parameter receives a gradient"
        );
    }
}

#[test]
fn deterministic_with_manual_seed() {
    let _rng = torch_rng();
    let run = || {
        tch::manual_seed(42);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = Sdf4chd::new(&vs.root(), &test_config()).unwrap();
        let p = Tensor::rand([2, 64, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let d = Tensor::ones([2, 6], (Kind::Float, Device::Cpu));
        let z_s = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
        let z_ds = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
        let (s0, s1) = model.forward(&p, &d, &z_s, &z_ds);
        (s0, s1, model.lipschitz_bound())
    };
    let (a0, a1, al) = run();
    let (b0, b1, bl) = run();
    assert!(a0.equal(&b0) && a1.equal(&b1) && al.equal(&bl));
}

#[test]
fn lipschitz_off_is_plain_and_bound_is_zero() {
    let _rng = torch_rng();
    let cfg = NetworkConfig {
        lipschitz: false,
        instance_norm: false,
        ..test_config()
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let model = Sdf4chd::new(&vs.root(), &cfg).unwrap();
    assert_eq!(model.lipschitz_bound().double_value(&[]), 0.0);
    assert!(model.type_decoder.layers.iter().all(|l| l.c.is_none()));
    let with = nn::VarStore::new(Device::Cpu);
    let with_model = Sdf4chd::new(&with.root(), &test_config()).unwrap();
    assert_eq!(with_model.parameter_count(), model.parameter_count() + 4);
}

#[test]
fn leaky_relu_any_slope() {
    let _rng = torch_rng();
    let x = Tensor::randn([1000], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    for slope in [0.01, 0.02, 0.2] {
        let y = leaky_relu(&x, slope);
        let want = x.maximum(&(&x * slope));
        assert!(max_abs_diff(&y, &want) < 1e-6);
        let g = Tensor::run_backward(&[y.sum(Kind::Float)], &[&x], false, false).remove(0);
        let want_g = x.gt(0.0).to_kind(Kind::Float) * (1.0 - slope) + slope;
        assert!(max_abs_diff(&g, &want_g) < 1e-6, "slope {slope}");
    }
}
