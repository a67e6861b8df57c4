//! Proves the libtorch toolchain: tch links, runs and computes.
use tch::{Device, Kind, Tensor};

use crate::util::torch_rng;

#[test]
fn tch_matmul_runs_on_the_pinned_libtorch() {
    let _rng = torch_rng();
    let a = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).reshape([2, 2]);
    let b = a.matmul(&a.transpose(0, 1));
    let v: Vec<f32> = b.reshape([-1]).try_into().unwrap();
    assert_eq!(v, vec![5.0, 11.0, 11.0, 25.0]);
    let r = Tensor::randn([64, 64], (Kind::Float, Device::Cpu));
    let eye = Tensor::eye(64, (Kind::Float, Device::Cpu));
    let diff: f64 = (r.matmul(&eye) - &r)
        .abs()
        .sum(Kind::Double)
        .double_value(&[]);
    assert!(diff < 1e-3, "identity product differs by {diff}");
}
