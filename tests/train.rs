//! Training, checkpoints and type templates on a tiny phantom cohort.

use std::path::Path;

use crate::util::{tiny_cohort, torch_rng};
use chdmesh::base::anatomy::{Diagnosis, LabelConvention, Structure};
use chdmesh::labelmap::dataset::{read_diagnosis_table, Split};
use chdmesh::labelmap::nifti;
use chdmesh::model::checkpoint::{self, CONFIG_FILE, WEIGHTS_FILE};
use chdmesh::model::config::NetworkConfig;
use chdmesh::model::samples::CHANNELS;
use chdmesh::model::settings::{learning_rate, Phase, LR_FLOOR};
use chdmesh::model::template;
use chdmesh::model::train::{self, TrainOptions};
use chdmesh::phantom::{self, CohortOptions};
use tch::Tensor;

fn cohort(dir: &Path) {
    tiny_cohort(dir);
    let rows = read_diagnosis_table(&dir.join("diagnosis.csv")).unwrap();
    assert!(
        rows.iter().any(|r| r.split == Some(Split::Train)),
        "the cohort has no training subjects"
    );
}

fn tiny() -> NetworkConfig {
    NetworkConfig {
        preset: "tiny".into(),
        width: 32,
        type_mlp_layers: 2,
        flow_mlp_layers: 2,
        correction_mlp_layers: 2,
        ..NetworkConfig::small()
    }
}

fn options(data: &Path, out: &Path, steps: usize) -> TrainOptions {
    let mut o = TrainOptions::new(data, out, "small").unwrap();
    o.network = tiny();
    o.train.steps = steps;
    o.train.points = 256;
    o.train.lr = 2e-3;
    o.train.pretrain_steps = 5;
    o.train.alter_period = 3;
    o.train.joint_after = steps / 2;
    o.checkpoint_every = steps;
    o.progress = false;
    o.command_line = vec!["test".into()];
    o
}

fn err_text<T>(r: chdmesh::Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn loss_decreases() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    cohort(&data);
    let mut o = options(&data, &tmp.path().join("model"), 30);
    o.train.joint_after = 0;
    o.train.points = 512;
    let r = train::train(&o).unwrap();
    assert_eq!(r.step, 30);
    assert_eq!(r.losses.len(), 30);
    let mean = |s: &[train::StepLoss]| s.iter().map(|l| l.loss).sum::<f64>() / s.len() as f64;
    let (first, last) = (mean(&r.losses[..5]), mean(&r.losses[25..]));
    eprintln!("loss: first 5 steps {first:.5}, last 5 steps {last:.5}");
    assert!(
        last < 0.9 * first,
        "loss did not decrease: first 5 steps {first}, last 5 {last}"
    );
    let log = std::fs::read_to_string(tmp.path().join("model").join(checkpoint::LOG_FILE)).unwrap();
    assert!(log.starts_with(train::LOG_HEADER));
    assert_eq!(log.lines().filter(|l| l.contains(",joint,")).count(), 30);
    assert_eq!(log.lines().filter(|l| l.contains(",pretrain,")).count(), 5);
}

/// The named tensors of `files` in a model directory, sorted by name.
fn tensors(dir: &Path, files: &[&str]) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = files
        .iter()
        .flat_map(|f| Tensor::read_safetensors(dir.join(f)).unwrap())
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Weights, codes and optimiser moments.
fn variables(dir: &Path) -> Vec<(String, Tensor)> {
    tensors(dir, &[WEIGHTS_FILE, checkpoint::OPTIMIZER_FILE])
}

#[test]
fn resume_reproduces_the_uninterrupted_run() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    cohort(&data);
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let mut oa = options(&data, &a, 12);
    oa.checkpoint_every = 6;
    let ra = train::train(&oa).unwrap();
    assert_eq!(ra.step, 12);

    let mut ob = options(&data, &b, 12);
    ob.checkpoint_every = 6;
    ob.stop_after = Some(6);
    assert_eq!(train::train(&ob).unwrap().step, 6);
    assert_eq!(checkpoint::read_config(&b).unwrap().step, 6);
    ob.stop_after = None;
    ob.resume = true;
    let rb = train::train(&ob).unwrap();
    assert_eq!(rb.resumed_from, Some(6));
    assert_eq!(rb.step, 12);
    assert_eq!(rb.losses.len(), 6);
    for (x, y) in ra.losses[6..].iter().zip(&rb.losses) {
        assert_eq!(x.loss, y.loss);
    }
    let (va, vb) = (variables(&a), variables(&b));
    assert_eq!(va.len(), vb.len());
    assert!(
        va.iter().any(|(k, _)| k == "codes.z_s") && va.iter().any(|(k, _)| k == "m.codes.z_ds")
    );
    for ((ka, ta), (kb, tb)) in va.iter().zip(&vb) {
        assert_eq!(ka, kb);
        let diff = (ta - tb).abs().max().double_value(&[]);
        assert_eq!(diff, 0.0, "{ka} differs by {diff}");
    }
    let (ca, cb) = (
        checkpoint::read_config(&a).unwrap(),
        checkpoint::read_config(&b).unwrap(),
    );
    assert_eq!(ca.adam_steps, cb.adam_steps);
    assert_eq!(ca.data_fingerprint, cb.data_fingerprint);

    // Training again into a model directory without resume is refused, and
    // so is writing a model over another folder.
    let e = err_text(train::train(&options(&data, &b, 12)));
    assert!(e.contains("already holds a model"), "{e}");
    let e = err_text(train::train(&options(&data, &data, 12)));
    assert!(e.contains("not a model directory"), "{e}");
    assert!(data.join("diagnosis.csv").is_file());

    // Resuming with other settings is refused.
    let mut oc = options(&data, &b, 12);
    oc.resume = true;
    oc.train.lr = 1e-3;
    assert!(err_text(train::train(&oc)).contains("training settings"));
}

#[test]
fn fine_tuning_starts_from_the_parent_and_records_its_recipe() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    cohort(&data);
    let parent = tmp.path().join("parent");
    train::train(&options(&data, &parent, 8)).unwrap();

    // One step at a vanishing learning rate: the weights and codes must be
    // the parent's (a fresh initialisation differs by O(0.1)).
    let child = tmp.path().join("child");
    let mut o = options(&data, &child, 1);
    o.init_from = Some(parent.clone());
    o.train.lr = 1e-12;
    o.train.joint_after = 0;
    let r = train::train(&o).unwrap();
    assert_eq!(r.step, 1);
    let (vp, vc) = (
        tensors(&parent, &[WEIGHTS_FILE]),
        tensors(&child, &[WEIGHTS_FILE]),
    );
    assert_eq!(vp.len(), vc.len());
    assert!(vc.iter().any(|(k, _)| k == "codes.z_s"));
    for ((kp, tp), (kc, tc)) in vp.iter().zip(&vc) {
        assert_eq!(kp, kc);
        let diff = (tp - tc).abs().max().double_value(&[]);
        assert!(
            diff < 1e-8,
            "{kp} moved by {diff}: not started from the parent"
        );
    }
    let log = std::fs::read_to_string(child.join(checkpoint::LOG_FILE)).unwrap();
    assert_eq!(
        log.lines().filter(|l| l.contains(",pretrain,")).count(),
        0,
        "fine-tuning pretrained again"
    );
    let c = checkpoint::read_config(&child).unwrap();
    let lineage = c.init_from.expect("the parent is recorded");
    let pc = checkpoint::read_config(&parent).unwrap();
    assert_eq!(lineage.step, 8);
    assert_eq!(lineage.train, pc.train);
    assert_eq!(lineage.command_line, pc.command_line);
    assert!(pc.init_from.is_none());

    // A fine-tune can be interrupted and resumed like any run.
    let tuned = tmp.path().join("tuned");
    let mut o = options(&data, &tuned, 6);
    o.init_from = Some(parent.clone());
    o.train.joint_after = 0;
    o.stop_after = Some(3);
    train::train(&o).unwrap();
    o.stop_after = None;
    o.resume = true;
    assert_eq!(train::train(&o).unwrap().resumed_from, Some(3));

    // Resuming it from another parent, or fine-tuning with another network
    // or on other data, is refused with the file named.
    let mut o2 = o.clone();
    o2.init_from = Some(child.clone());
    let e = err_text(train::train(&o2));
    assert!(e.contains("initialised from another model"), "{e}");
    let mut o3 = options(&data, &tmp.path().join("wide"), 2);
    o3.init_from = Some(parent.clone());
    o3.network.width = 48;
    let e = err_text(train::train(&o3));
    assert!(e.contains("network") && e.contains(CONFIG_FILE), "{e}");
    let other = tmp.path().join("other");
    phantom::write_cohort(
        &other,
        &CohortOptions {
            n: 14,
            types: vec![],
            seed: 2,
            size: 48,
            spacing_mm: 3.5,
            image: None,
            ..CohortOptions::ellipsoid()
        },
        &|_, _| {},
    )
    .unwrap();
    let mut o4 = options(&other, &tmp.path().join("elsewhere"), 2);
    o4.init_from = Some(parent.clone());
    let e = err_text(train::train(&o4));
    assert!(e.contains("other data"), "{e}");
    let mut o5 = options(&data, &tmp.path().join("orphan"), 2);
    o5.init_from = Some(tmp.path().join("missing"));
    assert!(err_text(train::train(&o5)).contains("missing"));
}

#[test]
fn bad_model_directories_are_errors() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    cohort(&data);
    // A small-preset model (a single cheap step).
    let dir = tmp.path().join("small");
    let mut o = options(&data, &dir, 1);
    o.network = NetworkConfig::small();
    o.train.pretrain_steps = 0;
    o.train.points = 16;
    train::train(&o).unwrap();
    let m = checkpoint::load(&dir).unwrap();
    assert_eq!(m.config.preset, "small");
    assert_eq!(m.z_s.size(), [14, 27, 4, 4, 4]);

    // No config.json.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(err_text(checkpoint::load(&empty)).contains(CONFIG_FILE));
    // Unparsable config.json.
    std::fs::write(empty.join(CONFIG_FILE), "{ not json").unwrap();
    assert!(err_text(checkpoint::load(&empty)).contains("cannot parse"));

    // The weights of the small preset, a config claiming paper.
    let wrong = tmp.path().join("wrong");
    std::fs::create_dir_all(&wrong).unwrap();
    std::fs::copy(dir.join(WEIGHTS_FILE), wrong.join(WEIGHTS_FILE)).unwrap();
    let mut cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join(CONFIG_FILE)).unwrap()).unwrap();
    cfg["network"] = serde_json::to_value(NetworkConfig::paper()).unwrap();
    cfg["preset"] = "paper".into();
    std::fs::write(wrong.join(CONFIG_FILE), serde_json::to_vec(&cfg).unwrap()).unwrap();
    let e = err_text(checkpoint::load(&wrong));
    assert!(
        e.contains("'paper'") && e.contains("'small'") && e.contains(WEIGHTS_FILE),
        "{e}"
    );

    // Truncated weights.
    let cut = tmp.path().join("cut");
    std::fs::create_dir_all(&cut).unwrap();
    std::fs::copy(dir.join(CONFIG_FILE), cut.join(CONFIG_FILE)).unwrap();
    let bytes = std::fs::read(dir.join(WEIGHTS_FILE)).unwrap();
    std::fs::write(cut.join(WEIGHTS_FILE), &bytes[..bytes.len() / 2]).unwrap();
    let e = err_text(checkpoint::load(&cut));
    assert!(e.contains(WEIGHTS_FILE), "{e}");
    // Weights missing entirely.
    std::fs::remove_file(cut.join(WEIGHTS_FILE)).unwrap();
    assert!(err_text(checkpoint::load(&cut)).contains(WEIGHTS_FILE));
}

#[test]
fn bad_training_data_are_errors() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    // Empty folder: no diagnosis.csv.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = err_text(train::train(&options(&empty, &tmp.path().join("m0"), 2)));
    assert!(e.contains("diagnosis.csv"), "{e}");
    // A table without training subjects.
    std::fs::write(
        empty.join("diagnosis.csv"),
        "subject,ASD,VSD,DORV,PuA,ToF,TGA,split\nx,0,0,0,0,0,0,test\n",
    )
    .unwrap();
    let e = err_text(train::train(&options(&empty, &tmp.path().join("m0"), 2)));
    assert!(
        e.contains("no training subjects in") && e.contains("diagnosis.csv"),
        "{e}"
    );

    // A label map without the pulmonary artery.
    let data = tmp.path().join("cohort");
    cohort(&data);
    let file = data.join("labels").join("phantom_0003.nii.gz");
    let mut map = nifti::read_label_map(&file, LabelConvention::ImageChd).unwrap();
    for l in map.data.iter_mut() {
        if *l == Structure::PA.label() {
            *l = 0;
        }
    }
    nifti::write_label_map(&file, &map, LabelConvention::ImageChd).unwrap();
    let e = err_text(train::train(&options(&data, &tmp.path().join("m1"), 2)));
    assert!(e.contains("phantom_0003.nii.gz") && e.contains("PA"), "{e}");
    assert!(!tmp.path().join("m1").exists());
    // A uniform share beyond the whole-grid quarter it comes from.
    for bad in [0.3, -0.1, f64::NAN] {
        let mut o = options(&data, &tmp.path().join("m2"), 2);
        o.train.uniform_fraction = bad;
        let e = err_text(train::train(&o));
        assert!(e.contains("uniform share") && e.contains("0.25"), "{e}");
        assert!(!tmp.path().join("m2").exists());
    }
}

#[test]
fn type_template_is_a_label_map() {
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("cohort");
    cohort(&data);
    let dir = tmp.path().join("model");
    train::train(&options(&data, &dir, 4)).unwrap();
    let m = checkpoint::load(&dir).unwrap();
    let d: Diagnosis = "VSD+PuA".parse().unwrap();
    let map = template::type_template_label_map(&m.model, &m.config.mapping, &d, 20);
    assert_eq!(map.dims, [20, 20, 20]);
    assert!(map.data.iter().all(|&l| l <= 7));
    // The grid spans the model's cube in mm.
    let c = m.config.mapping;
    let first = map.world([0.0, 0.0, 0.0]);
    let h = 2.0 * c.half_extent_mm / 20.0;
    for a in 0..3 {
        assert!((first[a] - (c.center_mm[a] - c.half_extent_mm + 0.5 * h)).abs() < 1e-9);
    }
    let out = tmp.path().join("t.nii.gz");
    nifti::write_label_map(&out, &map, LabelConvention::ImageChd).unwrap();
    let back = nifti::read_label_map(&out, LabelConvention::ImageChd).unwrap();
    assert_eq!(back.dims, map.dims);
    assert!(
        back.data == map.data,
        "labels changed in the NIfTI round trip"
    );
    // NIfTI stores the affine in f32.
    assert!((back.affine - map.affine).abs().max() < 1e-4);
}

#[test]
fn occupancy_to_labels_is_argmax_with_background() {
    let (dims, affine) = template::cube_grid(
        &chdmesh::base::anatomy::CubeMapping::new([0.0; 3], 10.0).unwrap(),
        2,
    );
    let mut ch: [Vec<f32>; CHANNELS] = std::array::from_fn(|_| vec![0.0; 8]);
    ch[2][0] = 0.9; // LA
    ch[5][0] = 0.7;
    ch[6][1] = 0.5; // PA exactly at the threshold
    ch[0][2] = 0.49; // below: background
    ch[3][3] = 0.8;
    ch[4][3] = 0.8; // tie: the first channel wins
    let map = template::occupancy_to_labels(&ch, dims, affine);
    assert_eq!(&map.data[..4], &[3, 7, 0, 4]);
    assert!(map.data[4..].iter().all(|&l| l == 0));
}

#[test]
fn phases_and_schedule() {
    let p: Vec<Phase> = (0..8).map(|s| Phase::of(s, 2, 6)).collect();
    use Phase::*;
    assert_eq!(p, [Shape, Shape, Type, Type, Shape, Shape, Joint, Joint]);
    assert_eq!(learning_rate(1.0, 0, 100), 1.0);
    assert!((learning_rate(1.0, 100, 100) - LR_FLOOR).abs() < 1e-12);
    assert!(learning_rate(1.0, 60, 100) < learning_rate(1.0, 40, 100));
}

#[test]
fn padding_oversamples_rare_types_to_pad_num() {
    // Types A x5, B x1, C x2 (first-appearance order A, B, C).
    let a = [0.0f32; 6];
    let b = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let c = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let diags = [a, a, b, a, c, a, a, c];
    let list = train::padded_subject_list(3, &diags, 4);
    // Every subject once, in order, then B to 4 entries and C to 4; A stays 5.
    assert_eq!(&list[..8], &[0, 1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(list.len(), 8 + 3 + 2);
    assert!(list[8..11].iter().all(|&i| i == 2));
    assert!(list[11..].iter().all(|&i| i == 4 || i == 7));
    assert_eq!(
        list,
        train::padded_subject_list(3, &diags, 4),
        "deterministic"
    );
    assert_eq!(
        train::padded_subject_list(3, &diags, 1),
        (0..8).collect::<Vec<_>>()
    );
    // Batches are distinct list entries, mapped to subjects.
    let batch = train::batch_indices(0, 7, &list, 4);
    assert_eq!(batch.len(), 4);
    assert!(batch.iter().all(|i| *i < 8));
    assert_eq!(batch, train::batch_indices(0, 7, &list, 4));
    assert_eq!(train::batch_indices(0, 0, &[5, 6], 3).len(), 3);
}
