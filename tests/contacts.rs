//! The type-space contact term (`model::contacts`): the contact classes of
//! a label map, the probe layout, and the two terms against a brute-force
//! evaluation of the same definitions.

use chdmesh::base::anatomy::Structure;
use chdmesh::labelmap::LabelMap;
use chdmesh::model::config::NetworkConfig;
use chdmesh::model::contacts::{
    contact_terms, mask_tensors, probe_offsets, subject_contacts, varying_pairs,
    CONTACT_PROBE_STRIDE, CONTACT_TOP_K,
};
use chdmesh::model::network::Sdf4chd;
use nalgebra::Matrix4;
use tch::{nn, Device, Kind, Tensor};

use crate::util::torch_rng;

/// 3 mm voxels (9 mm^2 faces): LV | RV touch over 4 faces; LA and RA have
/// myocardium between; PA touches RA over a single face; Ao is absent.
fn layout() -> LabelMap {
    let mut map = LabelMap::new([10, 4, 4], Matrix4::new_scaling(3.0));
    let mut put = |x: std::ops::Range<usize>,
                   y: std::ops::Range<usize>,
                   z: std::ops::Range<usize>,
                   s: Structure| {
        for k in z.clone() {
            for j in y.clone() {
                for i in x.clone() {
                    let v = map.index(i, j, k);
                    map.data[v] = s.label();
                }
            }
        }
    };
    put(0..2, 0..2, 0..2, Structure::LV);
    put(2..4, 0..2, 0..2, Structure::RV);
    put(6..7, 0..2, 0..2, Structure::LA);
    put(7..8, 0..2, 0..2, Structure::Myo);
    put(8..9, 0..2, 0..2, Structure::RA);
    // PA touches RA over one face (9 mm^2 >= 8) from the voxel beyond it.
    put(9..10, 0..1, 0..1, Structure::PA);
    map
}

#[test]
fn contact_classes_come_from_shared_faces() {
    let m = subject_contacts(&layout());
    let (lv, rv, la, ra, myo, ao, pa) = (
        Structure::LV.index(),
        Structure::RV.index(),
        Structure::LA.index(),
        Structure::RA.index(),
        Structure::Myo.index(),
        Structure::Ao.index(),
        Structure::PA.index(),
    );
    // LV-RV share 4 faces (36 mm^2), RA-PA one (9 mm^2): touching.
    for (a, b) in [(lv, rv), (ra, pa)] {
        assert_eq!((m.touching[a][b], m.touching[b][a]), (1.0, 1.0));
        assert_eq!(m.separated[a][b], 0.0);
    }
    // LA-RA never share a face (myocardium between): separated.
    assert_eq!((m.separated[la][ra], m.separated[ra][la]), (1.0, 1.0));
    assert_eq!(m.touching[la][ra], 0.0);
    // The myocardium and the diagonal are in neither class, whatever touches.
    for s in 0..7 {
        assert_eq!((m.separated[s][s], m.touching[s][s]), (0.0, 0.0));
        assert_eq!((m.separated[myo][s], m.touching[s][myo]), (0.0, 0.0));
    }
    // An absent structure shares no face: separated from every pool.
    assert_eq!(m.separated[ao][lv], 1.0);
    // Symmetric.
    for a in 0..7 {
        for b in 0..7 {
            assert_eq!(m.separated[a][b], m.separated[b][a]);
            assert_eq!(m.touching[a][b], m.touching[b][a]);
        }
    }
}

#[test]
fn varying_pairs_are_those_a_diagnosis_switches() {
    // A second subject with an "ASD" (LA touches RA, the septum voxel
    // relabelled) and LV-RV kept: only LA-RA varies between the two.
    let first = layout();
    let mut second = layout();
    for j in 0..2 {
        for k in 0..2 {
            let v = second.index(7, j, k);
            second.data[v] = Structure::LA.label();
        }
    }
    let (a, b) = (subject_contacts(&first), subject_contacts(&second));
    let (la, ra) = (Structure::LA.index(), Structure::RA.index());
    assert_eq!(
        b.touching[la][ra], 1.0,
        "the relabelled septum makes LA-RA touch"
    );
    let v = varying_pairs([&a, &b]);
    for i in 0..7 {
        for j in 0..7 {
            let expected = if (i, j) == (la, ra) || (i, j) == (ra, la) {
                1.0
            } else {
                0.0
            };
            assert_eq!(v[i][j], expected, "pair ({i}, {j})");
        }
    }
    // One subject alone switches nothing.
    assert!(varying_pairs([&b]).iter().flatten().all(|&x| x == 0.0));
}

#[test]
fn a_contact_below_the_threshold_is_in_neither_class() {
    // 2 mm voxels: one shared face is 4 mm^2, below the checker's 8.
    let mut map = LabelMap::new([4, 2, 2], Matrix4::new_scaling(2.0));
    let (a, b) = (map.index(0, 0, 0), map.index(1, 0, 0));
    map.data[a] = Structure::LV.label();
    map.data[b] = Structure::RV.label();
    let m = subject_contacts(&map);
    let (lv, rv) = (Structure::LV.index(), Structure::RV.index());
    assert_eq!((m.separated[lv][rv], m.touching[lv][rv]), (0.0, 0.0));
}

#[test]
fn probes_step_one_voxel_along_each_axis_both_ways() {
    let h = 0.25;
    let d: Vec<f32> = Vec::try_from(probe_offsets(12, h).view([-1])).unwrap();
    let mut seen = std::collections::BTreeSet::new();
    for row in d.chunks(3) {
        let nonzero: Vec<usize> = (0..3).filter(|&a| row[a] != 0.0).collect();
        assert_eq!(nonzero.len(), 1, "{row:?}");
        assert!((row[nonzero[0]].abs() - h as f32).abs() < 1e-7);
        seen.insert((nonzero[0], row[nonzero[0]] > 0.0));
    }
    assert_eq!(seen.len(), 6, "all six face directions: {seen:?}");
}

fn tiny_model() -> (nn::VarStore, Sdf4chd) {
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = NetworkConfig {
        preset: "tiny".into(),
        width: 24,
        type_mlp_layers: 1,
        flow_mlp_layers: 1,
        correction_mlp_layers: 1,
        ..NetworkConfig::small()
    };
    tch::manual_seed(3);
    let model = Sdf4chd::new(&vs.root(), &cfg).unwrap();
    (vs, model)
}

#[test]
fn contact_terms_match_a_brute_force_evaluation() {
    let _rng = torch_rng();
    let (_vs, model) = tiny_model();
    let (b, n) = (2i64, 40i64);
    tch::manual_seed(5);
    let p_t = Tensor::rand([b, n, 3], (Kind::Float, Device::Cpu)) * 1.6 - 0.8;
    let diag = Tensor::from_slice(&[0f32, 1., 0., 0., 1., 0., 0., 0., 0., 0., 0., 0.]).view([2, 6]);
    let mut m0 = subject_contacts(&layout());
    let m1 = m0.clone();
    m0.touching[Structure::LA.index()][Structure::Ao.index()] = 1.0;
    m0.touching[Structure::Ao.index()][Structure::LA.index()] = 1.0;
    let (sep_m, touch_m) = mask_tensors(&[&m0, &m1]);
    let h = 0.05;
    let (sep, touch) = contact_terms(&model, &p_t, &diag, &sep_m, &touch_m, h);

    // Brute force: the same definitions, one probe at a time.
    let k = (n + CONTACT_PROBE_STRIDE - 1) / CONTACT_PROBE_STRIDE;
    let offsets: Vec<f32> = Vec::try_from(probe_offsets(k, h).view([-1])).unwrap();
    let (mut sep_sum, mut miss_sum, mut n_touch) = (0f64, 0f64, 0f64);
    for bi in 0..b {
        let masks = if bi == 0 { &m0 } else { &m1 };
        let pts: Vec<f32> = Vec::try_from(p_t.get(bi).view([-1])).unwrap();
        let mut here = Vec::new();
        let mut there = Vec::new();
        for i in 0..k as usize {
            let x = &pts[3 * i * CONTACT_PROBE_STRIDE as usize..][..3];
            let y: Vec<f32> = (0..3).map(|a| x[a] + offsets[3 * i + a]).collect();
            let eval = |q: &[f32]| -> Vec<f64> {
                let t = model.type_template(
                    &Tensor::from_slice(q).view([1, 1, 3]),
                    &diag.get(bi).unsqueeze(0),
                );
                let v: Vec<f32> = Vec::try_from(t.view([-1])).unwrap();
                v.iter().map(|&s| (s as f64).clamp(0.0, 1.0)).collect()
            };
            here.push(eval(x));
            there.push(eval(&y));
        }
        for a in 0..7 {
            for c in 0..7 {
                let products: Vec<f64> =
                    (0..k as usize).map(|i| here[i][a] * there[i][c]).collect();
                if masks.separated[a][c] == 1.0 {
                    sep_sum += products.iter().sum::<f64>();
                }
                if masks.touching[a][c] == 1.0 {
                    let mut sorted = products.clone();
                    sorted.sort_by(|x, y| y.partial_cmp(x).unwrap());
                    let top = CONTACT_TOP_K.min(k) as usize;
                    let best = sorted[..top].iter().sum::<f64>() / top as f64;
                    miss_sum += (1.0 - best).powi(2);
                    n_touch += 1.0;
                }
            }
        }
    }
    let sep_expected = sep_sum / (b * k) as f64;
    let touch_expected = miss_sum / n_touch;
    assert!(
        sep_expected > 0.0 && touch_expected > 0.0,
        "a vacuous comparison"
    );
    assert!(
        (sep.double_value(&[]) - sep_expected).abs() < 1e-5 * sep_expected.max(1.0),
        "{} vs {sep_expected}",
        sep.double_value(&[])
    );
    assert!(
        (touch.double_value(&[]) - touch_expected).abs() < 1e-5,
        "{} vs {touch_expected}",
        touch.double_value(&[])
    );
}

#[test]
fn contact_terms_train_the_type_network_only() {
    let _rng = torch_rng();
    let (vs, model) = tiny_model();
    let p_t =
        (Tensor::rand([1, 30, 3], (Kind::Float, Device::Cpu)) * 1.6 - 0.8).set_requires_grad(true);
    let diag = Tensor::zeros([1, 6], (Kind::Float, Device::Cpu));
    let (sep_m, touch_m) = mask_tensors(&[&subject_contacts(&layout())]);
    let (sep, touch) = contact_terms(&model, &p_t, &diag, &sep_m, &touch_m, 0.05);
    (sep + touch).backward();
    // The points (hence the flow that made them) get no gradient ...
    assert!(!p_t.grad().defined() || p_t.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0);
    // ... while the type decoder does.
    let grads: f64 = vs
        .variables()
        .iter()
        .filter(|(k, _)| k.starts_with("type.decoder"))
        .map(|(_, v)| {
            let g = v.grad();
            if g.defined() {
                g.abs().sum(Kind::Float).double_value(&[])
            } else {
                0.0
            }
        })
        .sum();
    assert!(grads > 0.0);
}
