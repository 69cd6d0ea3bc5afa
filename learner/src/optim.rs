//! Adam and SGD over a `VarStore`, with their state readable and restorable — checkpoints need
//! the moment estimates, which tch's optimiser wrapper does not expose.
//!
//! The update is `torch.optim.Adam`'s single-tensor path (what PyTorch uses on CPU), term for
//! term: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − (lr / (1−β₁ᵗ)) · m / (√v / √(1−β₂ᵗ) + ε)`, with ε = 1e-8 and no weight decay.

use tch::{Kind, Tensor, nn};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    Adam { betas: (f64, f64), eps: f64 },
    Sgd,
}

pub struct Optim {
    rule: Rule,
    lr: f64,
    /// The VarStore's trainable variables, by name (sorted: a stable order for the state).
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken (Adam's t).
    t: i64,
}

impl Optim {
    pub fn adam(vs: &nn::VarStore, lr: f64, betas: (f64, f64)) -> Optim {
        Optim::new(vs, lr, Rule::Adam { betas, eps: 1e-8 })
    }

    /// Adam with another ε (stable-baselines3's PPO uses 1e-5).
    pub fn adam_eps(vs: &nn::VarStore, lr: f64, betas: (f64, f64), eps: f64) -> Optim {
        Optim::new(vs, lr, Rule::Adam { betas, eps })
    }

    pub fn sgd(vs: &nn::VarStore, lr: f64) -> Optim {
        Optim::new(vs, lr, Rule::Sgd)
    }

    fn new(vs: &nn::VarStore, lr: f64, rule: Rule) -> Optim {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |p: &Tensor| p.zeros_like().set_requires_grad(false);
        let (m, v) = match rule {
            Rule::Adam { .. } => {
                (params.iter().map(|(_, p)| zeros(p)).collect(), params.iter().map(|(_, p)| zeros(p)).collect())
            }
            Rule::Sgd => (Vec::new(), Vec::new()),
        };
        Optim { rule, lr, params, m, v, t: 0 }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    pub fn step(&mut self) {
        self.t += 1;
        let t = self.t as f64;
        tch::no_grad(|| match self.rule {
            Rule::Sgd => {
                for (_, p) in &mut self.params {
                    let g = p.grad();
                    if g.defined() {
                        *p -= g * self.lr;
                    }
                }
            }
            Rule::Adam { betas: (b1, b2), eps } => {
                let (bc1, bc2) = (1.0 - b1.powf(t), 1.0 - b2.powf(t));
                for (i, (_, p)) in self.params.iter_mut().enumerate() {
                    let g = p.grad();
                    if !g.defined() {
                        continue;
                    }
                    let (m, v) = (&mut self.m[i], &mut self.v[i]);
                    *m *= b1;
                    *m += &g * (1.0 - b1);
                    *v *= b2;
                    *v += &g * &g * (1.0 - b2);
                    let denom = v.sqrt() / bc2.sqrt() + eps;
                    *p -= (&*m / denom) * (self.lr / bc1);
                }
            }
        });
    }

    /// [`Optim::step`] for gradients computed outside libtorch (`sac_cpu`): `grad(name)` is the
    /// gradient of the parameter `name`, in its layout. Parameters and moments are updated in
    /// place, with `step`'s arithmetic element by element in f32 (CPU f32 parameters only).
    pub fn step_with<'g>(&mut self, grad: impl Fn(&str) -> &'g [f32]) {
        self.t += 1;
        // One step's coefficients for every parameter.
        let adam = match self.rule {
            Rule::Adam { betas, eps } => Some(AdamStep::new(self.lr, betas, eps, self.t)),
            Rule::Sgd => None,
        };
        for (i, (name, p)) in self.params.iter().enumerate() {
            let g = grad(name);
            // SAFETY: the parameter and its moments are distinct tensors, and no libtorch op
            // runs while these slices live.
            let p = unsafe { crate::blas::tensor_f32(p) };
            assert_eq!(g.len(), p.len(), "gradient of `{name}`");
            match adam {
                None => sgd_update(p, g, self.lr),
                Some(adam) => {
                    let (m, v) = unsafe { (crate::blas::tensor_f32(&self.m[i]), crate::blas::tensor_f32(&self.v[i])) };
                    adam.update(p, g, m, v);
                }
            }
        }
    }

    /// Scales the gradients so their global L2 norm is at most `max_norm`
    /// (`torch.nn.utils.clip_grad_norm_`); returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self.params.iter().map(|(_, p)| p.grad()).filter(|g| g.defined()).collect();
            if grads.is_empty() {
                return 0.0;
            }
            let sq: Vec<Tensor> = grads.iter().map(|g| g.pow_tensor_scalar(2).sum(Kind::Float)).collect();
            let norm = Tensor::stack(&sq, 0).sum(Kind::Float).sqrt().double_value(&[]);
            let coef = max_norm / (norm + 1e-6);
            if coef < 1.0 {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(coef);
                }
            }
            norm
        })
    }

    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// `(name, tensor)` pairs to save: `m.<param>`, `v.<param>` and `t`.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("t".to_string(), Tensor::from_slice(&[self.t]))];
        for (i, (name, _)) in self.params.iter().enumerate() {
            if let Rule::Adam { .. } = self.rule {
                out.push((format!("m.{name}"), self.m[i].shallow_clone()));
                out.push((format!("v.{name}"), self.v[i].shallow_clone()));
            }
        }
        out
    }

    /// Restores what [`Optim::state`] produced; a missing or misshapen entry is an error.
    pub fn load_state(&mut self, state: &[(String, Tensor)]) -> Result<(), OptimStateError> {
        let get = |k: &str| {
            state.iter().find(|(n, _)| n == k).map(|(_, t)| t).ok_or_else(|| OptimStateError::Missing(k.into()))
        };
        self.t = get("t")?.to_kind(Kind::Int64).int64_value(&[0]);
        if let Rule::Adam { .. } = self.rule {
            for (i, (name, p)) in self.params.iter().enumerate() {
                for (store, prefix) in [(&mut self.m, "m"), (&mut self.v, "v")] {
                    let src = get(&format!("{prefix}.{name}"))?;
                    if src.size() != p.size() {
                        let key = format!("{prefix}.{name}");
                        return Err(OptimStateError::Shape { key, saved: src.size(), param: p.size() });
                    }
                    tch::no_grad(|| store[i].copy_(&src.to_device(p.device()).to_kind(p.kind())));
                }
            }
        }
        Ok(())
    }
}

/// Why an optimiser's saved state does not fit it.
#[derive(Debug, thiserror::Error)]
pub enum OptimStateError {
    #[error("no `{0}`")]
    Missing(String),
    #[error("`{key}` is {saved:?}, the parameter {param:?}")]
    Shape { key: String, saved: Vec<i64>, param: Vec<i64> },
}

/// `p ← p − lr·g` in place: [`Optim`]'s SGD element by element in f32.
pub(crate) fn sgd_update(p: &mut [f32], g: &[f32], lr: f64) {
    assert_eq!(p.len(), g.len(), "SGD: parameter and gradient sizes");
    let lr = lr as f32;
    p.iter_mut().zip(g).for_each(|(p, g)| *p -= g * lr);
}

/// Adam's step `t` (from 1) as f32 coefficients: [`Optim`]'s update element by element, for
/// gradients computed outside libtorch (`Optim::step_with`, `reed_cpu`). The terms are
/// libtorch's, in its order: `addcdiv(p, m, √v/√(1−β₂ᵗ) + ε, −lr/(1−β₁ᵗ))`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamStep {
    b1: f32,
    a1: f32,
    b2: f32,
    a2: f32,
    sq_bc2: f32,
    eps: f32,
    step: f32,
}

impl AdamStep {
    pub(crate) fn new(lr: f64, (b1, b2): (f64, f64), eps: f64, t: i64) -> AdamStep {
        assert!(t >= 1, "Adam's steps count from 1");
        let t = t as f64;
        let (bc1, bc2) = (1.0 - b1.powf(t), 1.0 - b2.powf(t));
        AdamStep {
            b1: b1 as f32,
            a1: (1.0 - b1) as f32,
            b2: b2 as f32,
            a2: (1.0 - b2) as f32,
            sq_bc2: bc2.sqrt() as f32,
            eps: eps as f32,
            step: (lr / bc1) as f32,
        }
    }

    /// The parameters `p` and moments `m`, `v` in place from the gradient `g`. Zipped
    /// slices, so the loop compiles to vector instructions (an indexed loop over four
    /// buffers stayed scalar, with its pointers reloaded every element).
    pub(crate) fn update(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        assert!(p.len() == g.len() && p.len() == m.len() && p.len() == v.len(), "Adam: buffer sizes");
        let AdamStep { b1, a1, b2, a2, sq_bc2, eps, step } = *self;
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = *m * b1 + g * a1;
            *v = *v * b2 + g * g * a2;
            *p -= (*m / (v.sqrt() / sq_bc2 + eps)) * step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::OptimizerConfig;

    fn net(seed: i64) -> (nn::VarStore, nn::Linear) {
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let l = nn::linear(vs.root() / "l", 4, 3, Default::default());
        (vs, l)
    }

    fn loss(l: &nn::Linear) -> Tensor {
        let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.25, 1.0, 0.0, -0.5, 3.0]).view([2, 4]);
        use tch::nn::Module;
        l.forward(&x).pow_tensor_scalar(2).sum(Kind::Float)
    }

    #[test]
    fn adam_matches_libtorchs_adam() {
        let (vs_a, la) = net(3);
        let (mut vs_b, lb) = net(4);
        vs_b.copy(&vs_a).unwrap();
        let mut ours = Optim::adam(&vs_a, 1e-2, (0.9, 0.999));
        let mut theirs = nn::Adam::default().build(&vs_b, 1e-2).unwrap();
        for _ in 0..20 {
            ours.backward_step(&loss(&la));
            theirs.backward_step(&loss(&lb));
        }
        let d = (&la.ws - &lb.ws).abs().max().double_value(&[]);
        assert!(d < 1e-6, "weights differ by {d}");
    }

    #[test]
    fn state_round_trips_so_training_continues_identically() {
        let (vs_a, la) = net(5);
        let mut a = Optim::adam(&vs_a, 1e-2, (0.9, 0.999));
        for _ in 0..5 {
            a.backward_step(&loss(&la));
        }
        let (mut vs_b, lb) = net(6);
        vs_b.copy(&vs_a).unwrap();
        let mut b = Optim::adam(&vs_b, 1e-2, (0.9, 0.999));
        b.load_state(&a.state()).unwrap();
        for _ in 0..5 {
            a.backward_step(&loss(&la));
            b.backward_step(&loss(&lb));
        }
        assert_eq!((&la.ws - &lb.ws).abs().max().double_value(&[]), 0.0);
        let (vs_c, _) = net(1);
        let mut c = Optim::adam(&vs_c, 1e-2, (0.9, 0.999));
        assert!(c.load_state(&[]).is_err());
    }
}
