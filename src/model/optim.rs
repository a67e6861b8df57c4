//! Adam over named tensors in three groups (type, shape, codes), with
//! state that can be saved and restored, so that a resumed run matches the
//! uninterrupted one (the training module's documentation, item 6).

use std::collections::HashMap;

use tch::Tensor;

use crate::base::error::{Error, Result};
use crate::model::checkpoint::CODES_PATH;
use crate::model::network::{SHAPE_PATH, TYPE_PATH};

/// Adam's betas (the reference's).
pub const BETAS: (f64, f64) = (0.5, 0.999);
pub const ADAM_EPS: f64 = 1e-8;

/// Optimiser group of a VarStore variable name.
pub fn group_of(name: &str) -> Option<usize> {
    if name.starts_with(&format!("{TYPE_PATH}.")) {
        Some(0)
    } else if name.starts_with(&format!("{SHAPE_PATH}.")) {
        Some(1)
    } else if name.starts_with(&format!("{CODES_PATH}.")) {
        Some(2)
    } else {
        None
    }
}

struct AdamParam {
    name: String,
    group: usize,
    param: Tensor,
    m: Tensor,
    v: Tensor,
}

/// Adam over named tensors in three groups, with inspectable state.
/// Update (PyTorch's): `m = b1 m + (1-b1) g`, `v = b2 v + (1-b2) g^2`,
/// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`, `t` the
/// group's step count. Parameters without a gradient are skipped.
pub struct Adam {
    params: Vec<AdamParam>,
    pub steps: [u64; 3],
}

impl Adam {
    /// Adam over `vars` (name, tensor), sorted by name; variables outside
    /// the three groups are ignored.
    pub fn new(vars: impl IntoIterator<Item = (String, Tensor)>) -> Adam {
        let mut params: Vec<AdamParam> = vars
            .into_iter()
            .filter_map(|(name, param)| {
                let group = group_of(&name)?;
                let m = param.zeros_like();
                let v = param.zeros_like();
                Some(AdamParam {
                    name,
                    group,
                    param,
                    m,
                    v,
                })
            })
            .collect();
        params.sort_by(|a, b| a.name.cmp(&b.name));
        Adam {
            params,
            steps: [0; 3],
        }
    }

    /// Switches gradient tracking on for the variables of the groups marked
    /// in `active` and off for the others, so that a phase's backward pass
    /// skips what it does not train (e.g. the flow's weights in a type-only
    /// step). The trained groups' gradients are unchanged.
    pub fn set_trainable(&mut self, active: [bool; 3]) {
        for p in &mut self.params {
            if p.param.requires_grad() != active[p.group] {
                let _ = p.param.set_requires_grad(active[p.group]);
            }
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.param.zero_grad();
        }
    }

    /// One step of the groups marked in `active`, at learning rate `lr`.
    pub fn step(&mut self, active: [bool; 3], lr: f64) {
        let (b1, b2) = BETAS;
        for (g, on) in active.iter().enumerate() {
            if *on {
                self.steps[g] += 1;
            }
        }
        tch::no_grad(|| {
            for p in &mut self.params {
                if !active[p.group] {
                    continue;
                }
                let grad = p.param.grad();
                if !grad.defined() {
                    continue;
                }
                let t = self.steps[p.group] as i32;
                let bc1 = 1.0 - b1.powi(t);
                let bc2 = 1.0 - b2.powi(t);
                p.m.copy_(&(&p.m * b1 + &grad * (1.0 - b1)));
                p.v.copy_(&(&p.v * b2 + &grad * &grad * (1.0 - b2)));
                let denom = p.v.sqrt() / bc2.sqrt() + ADAM_EPS;
                let update = &p.m / denom * (lr / bc1);
                p.param.copy_(&(&p.param - update));
            }
        });
    }

    /// The moments as named tensors (`m.<var>`, `v.<var>`).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len());
        for p in &self.params {
            out.push((format!("m.{}", p.name), p.m.shallow_clone()));
            out.push((format!("v.{}", p.name), p.v.shallow_clone()));
        }
        out
    }

    /// Restores moments saved by [`state`](Self::state).
    pub fn restore(&mut self, moments: &HashMap<String, Tensor>, steps: [u64; 3]) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for p in &mut self.params {
                for (prefix, dst) in [("m", &mut p.m), ("v", &mut p.v)] {
                    let key = format!("{prefix}.{}", p.name);
                    let src = moments.get(&key).ok_or_else(|| {
                        Error::Invalid(format!("optimizer state: '{key}' is missing"))
                    })?;
                    dst.f_copy_(src)
                        .map_err(|e| Error::Invalid(format!("optimizer state '{key}': {e}")))?;
                }
            }
            Ok(())
        })?;
        self.steps = steps;
        Ok(())
    }
}
