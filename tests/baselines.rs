//! The paper's baselines (NDF, DeepSDF, conditional DeepSDF) as presets:
//! their layers, their forward passes against hand compositions, and the
//! same training, evaluation and sampling commands as SDF4CHD.

use std::path::Path;

use crate::util::{chdmesh, chdmesh_ok, tiny_cohort, torch_rng};
use chdmesh::model::checkpoint;
use chdmesh::model::config::{Architecture, NetworkConfig, PRESETS};
use chdmesh::model::network::{instance_norm, output_activation, sample_grid, Sdf4chd};
use chdmesh::model::train::{self, TrainOptions};
use tch::{nn, Device, Kind, Tensor};

/// Parameters of linear layers with biases.
fn linear(dims: &[(usize, usize)]) -> usize {
    dims.iter().map(|(i, o)| i * o + o).sum()
}

#[test]
fn baseline_presets_have_the_parts_the_paper_describes() {
    let _rng = torch_rng();
    for base in ["small", "paper"] {
        for (suffix, arch) in [
            ("ndf", Architecture::Ndf),
            ("deepsdf", Architecture::Deepsdf),
            ("cdeepsdf", Architecture::Cdeepsdf),
        ] {
            let name = format!("{base}-{suffix}");
            assert!(PRESETS.contains(&name.as_str()), "{name} listed");
            let cfg = NetworkConfig::from_preset(&name).unwrap();
            assert_eq!(cfg.architecture, arch);
            assert_eq!(cfg.preset, name);
            // Same sizes as the base preset; the Lipschitz layers only where a template exists.
            let b = NetworkConfig::from_preset(base).unwrap();
            assert_eq!(
                (cfg.width, cfg.type_mlp_layers, cfg.z_s_dim, cfg.latent_res),
                (b.width, b.type_mlp_layers, b.z_s_dim, b.latent_res)
            );
            assert_eq!(cfg.lipschitz, arch == Architecture::Ndf);
            let vs = nn::VarStore::new(Device::Cpu);
            let m = Sdf4chd::new(&vs.root(), &cfg).unwrap();
            assert_eq!(m.type_encoder.is_some(), arch == Architecture::Cdeepsdf);
            assert_eq!(m.flow_net.is_some(), arch == Architecture::Ndf);
            assert!(m.correction.is_none());
            assert_eq!(m.require_template().is_ok(), arch == Architecture::Ndf);
        }
    }
    assert!(NetworkConfig::from_preset("small-foo").is_err());
    assert!(NetworkConfig::from_preset("tiny-ndf").is_err());
}

#[test]
fn the_paper_deepsdf_is_eight_layers_of_512_with_the_input_again_at_layer_4() {
    let _rng = torch_rng();
    let cfg = NetworkConfig::from_preset("paper-deepsdf").unwrap();
    assert_eq!(cfg.decoder_skip_layer(), Some(4));
    let vs = nn::VarStore::new(Device::Cpu);
    let m = Sdf4chd::new(&vs.root(), &cfg).unwrap();
    let input = 39 + 27; // PE6(p), z_s(p)
    let dims = [
        (input, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512 + input, 512),
        (512, 512),
        (512, 512),
        (512, 7),
    ];
    assert_eq!(m.type_decoder.layers.len(), 8);
    for (l, (i, o)) in m.type_decoder.layers.iter().zip(dims) {
        assert_eq!(l.ws.size(), [o as i64, i as i64]);
        assert!(l.c.is_none());
    }
    assert_eq!(m.parameter_count(), linear(&dims));
    // The conditional one adds T_enc (as ours) and z_t (32) to the input.
    let c = NetworkConfig::from_preset("paper-cdeepsdf").unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let mc = Sdf4chd::new(&vs.root(), &c).unwrap();
    let enc = linear(&[
        (6, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512, 32),
    ]);
    let cin = input + 32;
    let cdims = [
        (cin, 512),
        (512, 512),
        (512, 512),
        (512, 512),
        (512 + cin, 512),
        (512, 512),
        (512, 512),
        (512, 7),
    ];
    assert_eq!(mc.parameter_count(), enc + linear(&cdims));
    // NDF: our decoder without the type input (39 -> ..), our flow, no encoder or correction.
    let n = NetworkConfig::from_preset("paper-ndf").unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let mn = Sdf4chd::new(&vs.root(), &n).unwrap();
    assert_eq!(mn.type_decoder.layers[0].ws.size(), [512, 39]);
    assert_eq!(n.decoder_skip_layer(), None);
    let ours = NetworkConfig::paper();
    let vs = nn::VarStore::new(Device::Cpu);
    let mo = Sdf4chd::new(&vs.root(), &ours).unwrap();
    let corr = mo
        .correction
        .as_ref()
        .unwrap()
        .parameters()
        .iter()
        .map(|t| t.numel())
        .sum::<usize>();
    let enc_ours = mo
        .type_encoder
        .as_ref()
        .unwrap()
        .parameters()
        .iter()
        .map(|t| t.numel())
        .sum::<usize>();
    assert_eq!(
        mn.parameter_count(),
        mo.parameter_count() - corr - enc_ours - 32 * 512
    );
}

fn small_model(preset: &str) -> (nn::VarStore, Sdf4chd) {
    let cfg = NetworkConfig {
        width: 24,
        type_mlp_layers: 2,
        flow_mlp_layers: 1,
        correction_mlp_layers: 1,
        ..NetworkConfig::from_preset(preset).unwrap()
    };
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = Sdf4chd::new(&vs.root(), &cfg).unwrap();
    (vs, m)
}

fn inputs() -> (Tensor, Tensor, Tensor, Tensor) {
    tch::manual_seed(12);
    let p = Tensor::rand([2, 50, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let d = Tensor::from_slice(&[0f32, 1., 0., 1., 0., 0., 1., 0., 0., 0., 0., 1.]).view([2, 6]);
    let z_s = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
    let z_ds = Tensor::randn([2, 27, 4, 4, 4], (Kind::Float, Device::Cpu));
    (p, d, z_s, z_ds)
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn deepsdf_decodes_the_point_and_its_code_directly() {
    let _rng = torch_rng();
    let (p, d, z_s, z_ds) = inputs();
    let (_vs, m) = small_model("small-deepsdf");
    let (s0, s1) = m.forward(&p, &d, &z_s, &z_ds);
    assert_eq!(s0.size(), [2, 50, 7]);
    assert!(s0.equal(&s1), "no correction");
    // By hand: T_dec(cat[PE6(p), z_s(p)]) with the input re-fed at the skip layer.
    let shape = sample_grid(&instance_norm(&z_s), &p);
    let raw = m.type_decoder.forward_with(&p, None, Some(&shape));
    assert!(max_diff(&s0, &output_activation(&raw)) < 1e-6);
    // The diagnosis plays no part; the code does.
    let other = Tensor::zeros([2, 6], (Kind::Float, Device::Cpu));
    assert!(m.forward(&p, &other, &z_s, &z_ds).0.equal(&s0));
    assert!(max_diff(&m.forward(&p, &d, &(&z_s * -1.0), &z_ds).0, &s0) > 1e-4);
}

#[test]
fn conditional_deepsdf_reads_the_diagnosis() {
    let _rng = torch_rng();
    let (p, d, z_s, z_ds) = inputs();
    let (_vs, m) = small_model("small-cdeepsdf");
    let (s0, s1) = m.forward(&p, &d, &z_s, &z_ds);
    assert!(s0.equal(&s1));
    let z_t = m.type_encoder.as_ref().unwrap().forward(&d);
    let shape = sample_grid(&instance_norm(&z_s), &p);
    let raw = m.type_decoder.forward_with(&p, Some(&z_t), Some(&shape));
    assert!(max_diff(&s0, &output_activation(&raw)) < 1e-6);
    let other = Tensor::zeros([2, 6], (Kind::Float, Device::Cpu));
    assert!(max_diff(&m.forward(&p, &other, &z_s, &z_ds).0, &s0) > 1e-5);
}

#[test]
fn ndf_deforms_one_template_whatever_the_type() {
    let _rng = torch_rng();
    let (p, d, z_s, z_ds) = inputs();
    let (_vs, m) = small_model("small-ndf");
    let (s0, s1) = m.forward(&p, &d, &z_s, &z_ds);
    assert!(s0.equal(&s1));
    let p_t = m.flow(&p, &z_s, true).tanh();
    let raw = m.type_decoder.forward_with(&p_t, None, None);
    assert!(max_diff(&s0, &output_activation(&raw)) < 1e-6);
    let other = Tensor::zeros([2, 6], (Kind::Float, Device::Cpu));
    assert!(m.type_template(&p, &d).equal(&m.type_template(&p, &other)));
}

fn train_tiny(data: &Path, out: &Path, preset: &str) {
    let _rng = torch_rng();
    let mut o = TrainOptions::new(data, out, preset).unwrap();
    o.network = NetworkConfig {
        preset: format!("tiny-{preset}"),
        width: 24,
        type_mlp_layers: 2,
        flow_mlp_layers: 1,
        correction_mlp_layers: 1,
        ..o.network
    };
    o.train.steps = 6;
    o.train.points = 256;
    o.train.pretrain_steps = 2;
    o.train.alter_period = 2;
    o.train.joint_after = 4;
    o.checkpoint_every = 6;
    o.progress = false;
    o.command_line = vec!["test".into()];
    let r = train::train(&o).unwrap();
    assert_eq!(r.step, 6);
    assert!(r.losses.iter().all(|l| l.loss.is_finite()));
    // The baselines train with the paper's loss: no contact terms.
    assert!(r
        .losses
        .iter()
        .all(|l| l.separated.is_none() && l.touching.is_none()));
}

#[test]
fn baselines_train_evaluate_compare_and_sample_through_the_same_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    tiny_cohort(&data);
    let cdeep = tmp.path().join("cdeepsdf");
    let ndf = tmp.path().join("ndf");
    train_tiny(&data, &cdeep, "small-cdeepsdf");
    train_tiny(&data, &ndf, "small-ndf");
    let loaded = {
        let _rng = torch_rng();
        checkpoint::load(&cdeep).unwrap()
    };
    assert_eq!(loaded.config.network.architecture, Architecture::Cdeepsdf);

    // No template to mesh: a clear error naming the model.
    let out = chdmesh(&[
        "type-template",
        "--model",
        cdeep.to_str().unwrap(),
        "--type",
        "VSD",
        "-o",
        tmp.path().join("t.nii.gz").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cdeepsdf")
            && err.contains("no type")
            && err.contains(cdeep.to_str().unwrap()),
        "{err}"
    );

    // compare: both models, one table with Dice and topology rows.
    let cmp = tmp.path().join("cmp");
    let compare = |iterations: &str, reuse: bool| {
        let mut args = vec![
            "compare",
            "--models",
            cdeep.to_str().unwrap(),
            ndf.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--split",
            "train",
            "--max-subjects",
            "1",
            "--fit-iterations",
            iterations,
            "--fit-points",
            "256",
            "-o",
            cmp.to_str().unwrap(),
        ];
        if reuse {
            args.push("--reuse");
        }
        let out = chdmesh_ok(&args);
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    compare("2", false);
    let md = std::fs::read_to_string(cmp.join("compare.md")).unwrap();
    for needle in [
        "| cdeepsdf (n=1) | cdeepsdf |",
        "| ndf (n=1) | ndf |",
        "## Topology of the reconstructions",
        "| cdeepsdf | unseen |",
        "## Defects kept in the reconstructions",
        "| ndf | unseen |",
    ] {
        assert!(md.contains(needle), "{needle} in\n{md}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cmp.join("compare.json")).unwrap()).unwrap();
    assert_eq!(json["models"].as_array().unwrap().len(), 2);
    assert_eq!(json["models"][0]["diagnosis"]["unseen"]["n"], 1);
    // Each unseen subject either has a defect or lacks it.
    let vsd = &json["models"][0]["defects"]["unseen"]["VSD"];
    assert_eq!(
        vsd["present"].as_u64().unwrap() + vsd["absent"].as_u64().unwrap(),
        1,
        "{vsd}"
    );
    assert!(cmp.join("ndf").join("eval.json").is_file());

    // --reuse: the same models and settings give the same table from the
    // stored evals; other fit settings are evaluated again.
    let err = compare("2", true);
    assert_eq!(err.matches("compare: reusing").count(), 2, "{err}");
    assert!(!err.contains("eval "), "a model was evaluated again: {err}");
    assert_eq!(std::fs::read_to_string(cmp.join("compare.md")).unwrap(), md);
    let err = compare("3", true);
    assert_eq!(err.matches("evaluating again").count(), 2, "{err}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cmp.join("ndf").join("eval.json")).unwrap()).unwrap();
    assert_eq!(json["fit"]["iterations"], 3);

    // sample: deterministic, one row per subject.
    let run = |dir: &Path| {
        chdmesh_ok(&[
            "sample",
            "--model",
            cdeep.to_str().unwrap(),
            "--types",
            "Normal,VSD",
            "--n",
            "2",
            "--size",
            "16",
            "-o",
            dir.to_str().unwrap(),
        ]);
        std::fs::read_to_string(dir.join("samples.csv")).unwrap()
    };
    let a = run(&tmp.path().join("s1"));
    let b = run(&tmp.path().join("s2"));
    assert_eq!(a, b);
    assert_eq!(a.lines().count(), 5, "{a}");
    assert!(a.lines().nth(1).unwrap().starts_with("Normal,0,"));

    // --largest-component: every structure of every written map is one piece.
    let dir = tmp.path().join("s-lcc");
    chdmesh_ok(&[
        "sample",
        "--model",
        cdeep.to_str().unwrap(),
        "--types",
        "VSD",
        "--n",
        "2",
        "--size",
        "24",
        "--write-maps",
        "--largest-component",
        "-o",
        dir.to_str().unwrap(),
    ]);
    assert!(std::fs::read_to_string(dir.join("samples.md"))
        .unwrap()
        .contains("largest component per structure"));
    for i in 0..2 {
        let path = dir.join("VSD").join(format!("{i:04}.nii.gz"));
        let map = chdmesh::labelmap::nifti::read_label_map(
            &path,
            chdmesh::base::anatomy::LabelConvention::ImageChd,
        )
        .unwrap();
        let cc = chdmesh::diagnose::components(&map);
        let mut pieces = std::collections::HashMap::new();
        for &(label, _) in &cc.info {
            *pieces.entry(label).or_insert(0) += 1;
        }
        assert!(
            pieces.values().all(|&n| n == 1),
            "{}: pieces per label {pieces:?}",
            path.display()
        );
    }
}
