//! The reward ensemble's training step (`reward.rs`: one minibatch of
//! `RewardEnsemble::train_epoch`) on the CPU with the forward and backward passes written out,
//! over the ensemble's own parameter tensors, in place; the members' gradients then go to the
//! ensemble's one Adam (`Optim::step_with`), as libtorch's would.
//!
//! Why: a minibatch of 128 pairs of 50-step segments is 12 800 rows a member through the
//! 3 × 256 trunk. libtorch runs each op over all of them — the bias, every LeakyReLU, the
//! tanh, their backward masks — so each is a pass over a 13 MB activation that has left the
//! cache since the op before. Here the rows go through in chunks of whole pairs (a few hundred
//! rows): a chunk's forward pass, its Bradley–Terry gradient and its backward pass run while
//! its activations are still in cache, and every layer's gradient is accumulated chunk by
//! chunk into one buffer (the gradient of a sum over pairs is the sum of theirs, so the result
//! is the same function, summed in another order). `learner/tests/reward_cpu.rs` checks the
//! losses, accuracies, every gradient and whole training rounds against libtorch's.
//!
//! Per member, for a minibatch of B pairs (σ⁰_b, σ¹_b) of L steps and targets
//! y_b = P[σ¹ ≻ σ⁰] ∈ {0, ½, 1} (`reward.rs`'s eq. 1–2):
//!   h⁰ = [s, a]  (base)   or   [lrelu(s W_seᵀ + b_se), lrelu(a W_aeᵀ + b_ae)]  (SAF)
//!   hˡ⁺¹ = lrelu(hˡ W_lᵀ + b_l),   r = tanh(hᴸ w_hᵀ + b_h)
//!   R_bk = Σ_t r(σᵏ_b[t]),   log p_b = log_softmax(R_b0, R_b1)
//!   L = −(1/B) Σ_b [(1 − y_b) log p_b0 + y_b log p_b1],   ∂L/∂R_bk = (p_bk − ŷ_bk) / B
//! with ŷ_b = (1 − y_b, y_b); every step t of a segment gets its segment's ∂L/∂R.

use std::collections::HashMap;

use tch::{Tensor, nn};

use super::{Preference, RewardConfig, RewardEnsemble};
use crate::blas::{BoundLinear, gemm, leaky_relu, leaky_relu_back, tanh, view};

/// About how many rows a chunk holds (whole pairs): 512 rows × 256 units is 512 KB an
/// activation, so a chunk's few activations stay in this CPU's cache.
const CHUNK_ROWS: usize = 512;

// `view`'s contract holds here: no libtorch op runs on the ensemble's tensors while a
// minibatch is computed, and the optimiser writes them only after it returns.

/// `{prefix}.weight` and `.bias` of the ensemble's `vars`.
fn bind(vars: &HashMap<String, Tensor>, prefix: &str) -> BoundLinear {
    BoundLinear::bind(vars, prefix).unwrap_or_else(|| panic!("no reward parameter `{prefix}.weight`"))
}

/// A member's `nn::Linear`s, through which this step's passes run.
impl BoundLinear {
    /// y (rows × out) = x Wᵀ + b, then LeakyReLU if `lrelu`.
    fn forward(&self, x: &[f32], rows: usize, lrelu: bool, y: &mut Vec<f32>) {
        // addmm as libtorch's linear runs it: the bias broadcast into the output, then
        // y ← x·Wᵀ + y.
        y.clear();
        let bias = view(&self.b);
        for _ in 0..rows {
            y.extend_from_slice(bias);
        }
        gemm(rows, self.inp, self.out, x, false, view(&self.w), true, 1.0, y);
        if lrelu {
            leaky_relu(y);
        }
    }

    /// Adds this layer's weight and bias gradients for dy (rows × out) and its input x to
    /// `grads`; writes dL/dx into `dx` if given.
    fn backward(
        &self,
        x: &[f32],
        dy: &[f32],
        rows: usize,
        grads: &mut HashMap<String, Vec<f32>>,
        dx: Option<&mut Vec<f32>>,
    ) {
        let gw = grads.get_mut(&self.w_name).expect("a gradient per parameter");
        gemm(self.out, rows, self.inp, dy, true, x, false, 1.0, gw);
        // The bias gradient sums every row's dy, terms of both signs that mostly cancel: summed
        // in f64 it is as exact as libtorch's cascade sum (in f32 row by row, several times less).
        let mut sum = vec![0f64; self.out];
        for row in dy.chunks_exact(self.out) {
            sum.iter_mut().zip(row).for_each(|(s, &d)| *s += d as f64);
        }
        let gb = grads.get_mut(&self.b_name).expect("a gradient per parameter");
        gb.iter_mut().zip(&sum).for_each(|(g, s)| *g = (*g as f64 + s) as f32);
        if let Some(dx) = dx {
            dx.resize(rows * self.inp, 0.0);
            gemm(rows, self.out, self.inp, dy, false, view(&self.w), false, 0.0, dx);
        }
    }
}

/// One member: its encoders (SAF) or none (base), its trunk and its head.
struct Member {
    encoders: Option<[BoundLinear; 2]>,
    trunk: Vec<BoundLinear>,
    head: BoundLinear,
}

/// A chunk's inputs and what its forward pass keeps for the backward pass, reused from chunk
/// to chunk.
#[derive(Default)]
struct Scratch {
    obs: Vec<f32>,
    act: Vec<f32>,
    /// The encoders' outputs (SAF).
    hs: Vec<f32>,
    ha: Vec<f32>,
    /// The input of each trunk layer and of the head.
    h: Vec<Vec<f32>>,
    /// r̂ per row (the head's tanh), then dL/dr̂ and dL/du in place.
    r: Vec<f32>,
    dh: Vec<f32>,
    dx: Vec<f32>,
}

/// The ensemble's members bound to its tensors: the forward passes, for training and for
/// prediction.
pub struct BoundEnsemble {
    obs_dim: usize,
    act_dim: usize,
    members: Vec<Member>,
}

/// The ensemble's members bound to its tensors, with a gradient buffer per parameter.
pub struct CpuReward {
    net: BoundEnsemble,
    grads: HashMap<String, Vec<f32>>,
    scratch: Scratch,
}

/// What one minibatch gave: the members' summed loss and, per member, how many of its strict
/// pairs it ranked right.
pub struct MinibatchStats {
    pub loss: f64,
    pub right: Vec<i64>,
}

impl BoundEnsemble {
    /// The members of the ensemble `vs` holds, its tensors shared (not copied): what they hold
    /// when a pass runs is what it computes with.
    pub fn bind(vs: &nn::VarStore, cfg: &RewardConfig) -> BoundEnsemble {
        Self::bind_vars(&vs.variables(), cfg)
    }

    fn bind_vars(vars: &HashMap<String, Tensor>, cfg: &RewardConfig) -> BoundEnsemble {
        let members = (0..cfg.members)
            .map(|m| {
                let p = format!("member{m}");
                let encoders = vars
                    .contains_key(&format!("{p}.state_encoder.weight"))
                    .then(|| [bind(vars, &format!("{p}.state_encoder")), bind(vars, &format!("{p}.action_encoder"))]);
                let trunk = (0..cfg.layers).map(|i| bind(vars, &format!("{p}.trunk.{i}"))).collect();
                Member { encoders, trunk, head: bind(vars, &format!("{p}.head")) }
            })
            .collect();
        BoundEnsemble { obs_dim: cfg.obs_dim as usize, act_dim: cfg.act_dim as usize, members }
    }

    /// The ensemble mean r̂(s, a) for `obs.len() / obs_dim` rows (row-major), as
    /// [`RewardEnsemble::predict_libtorch`] computes it, to the bit: every member's forward
    /// pass through the same MKL calls, libtorch's tanh, the members summed in order and
    /// divided by their count (`tests/reward_cpu.rs`).
    pub fn predict(&self, obs: &[f32], act: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.obs_dim;
        assert_eq!(act.len(), rows * self.act_dim, "one action per observation");
        let mut sc = Scratch { obs: obs.to_vec(), act: act.to_vec(), ..Scratch::default() };
        let mut sum = vec![0f32; rows];
        for m in 0..self.members.len() {
            self.pre_tanh(m, rows, &mut sc);
            tanh(&mut sc.r);
            sum.iter_mut().zip(&sc.r).for_each(|(s, r)| *s += r);
        }
        let n = self.members.len() as f32;
        sum.iter_mut().for_each(|s| *s /= n);
        sum
    }

    /// r̂ for the chunk's rows into `sc.r`, keeping each layer's input.
    fn forward(&self, m: usize, rows: usize, sc: &mut Scratch) {
        self.pre_tanh(m, rows, sc);
        // Training's tanh is glibc's, the function that was checked over seeds against
        // libtorch's step (docs/results.md §7); `predict` takes libtorch's own.
        sc.r.iter_mut().for_each(|v| *v = v.tanh());
    }

    /// The head's output before its tanh for the chunk's rows into `sc.r`, keeping each
    /// layer's input.
    fn pre_tanh(&self, m: usize, rows: usize, sc: &mut Scratch) {
        let net = &self.members[m];
        sc.h.resize(net.trunk.len() + 1, Vec::new());
        let x0 = &mut sc.h[0];
        x0.clear();
        match &net.encoders {
            Some([se, ae]) => {
                se.forward(&sc.obs, rows, true, &mut sc.hs);
                ae.forward(&sc.act, rows, true, &mut sc.ha);
                for (s, a) in sc.hs.chunks_exact(se.out).zip(sc.ha.chunks_exact(ae.out)) {
                    x0.extend_from_slice(s);
                    x0.extend_from_slice(a);
                }
            }
            None => {
                for (s, a) in sc.obs.chunks_exact(self.obs_dim).zip(sc.act.chunks_exact(self.act_dim)) {
                    x0.extend_from_slice(s);
                    x0.extend_from_slice(a);
                }
            }
        }
        for (l, layer) in net.trunk.iter().enumerate() {
            let (inp, out) = sc.h.split_at_mut(l + 1);
            layer.forward(&inp[l], rows, true, &mut out[0]);
        }
        net.head.forward(&sc.h[net.trunk.len()], rows, false, &mut sc.r);
    }
}

impl CpuReward {
    pub fn bind(ens: &RewardEnsemble) -> CpuReward {
        let vars = ens.vs.variables();
        let grads = vars.iter().map(|(name, t)| (name.clone(), vec![0.0; t.numel()])).collect();
        CpuReward { net: BoundEnsemble::bind_vars(&vars, &ens.cfg), grads, scratch: Scratch::default() }
    }

    /// The gradient of parameter `name` from the last [`CpuReward::minibatch`].
    pub fn grad(&self, name: &str) -> &[f32] {
        self.grads.get(name).unwrap_or_else(|| panic!("no reward parameter `{name}`"))
    }

    /// Member m's loss on pairs `order[m]` of `data` (every member on its own pairs, as
    /// `train_epoch` shuffles them), summed over members, with every gradient filled.
    pub fn minibatch(&mut self, data: &[Preference], order: &[&[usize]]) -> MinibatchStats {
        assert_eq!(order.len(), self.net.members.len(), "one order per member");
        self.grads.values_mut().for_each(|g| g.iter_mut().for_each(|v| *v = 0.0));
        let len = data[order[0][0]].obs[0].len() / self.net.obs_dim;
        let pairs_per_chunk = (CHUNK_ROWS / (2 * len)).max(1);
        let mut stats = MinibatchStats { loss: 0.0, right: vec![0; self.net.members.len()] };
        let mut sc = std::mem::take(&mut self.scratch);
        for (m, idx) in order.iter().enumerate() {
            let b = idx.len() as f64;
            let mut loss = 0.0f64;
            for chunk in idx.chunks(pairs_per_chunk) {
                let rows = chunk.len() * 2 * len;
                sc.obs.clear();
                sc.act.clear();
                for &i in chunk {
                    for k in 0..2 {
                        sc.obs.extend_from_slice(&data[i].obs[k]);
                        sc.act.extend_from_slice(&data[i].act[k]);
                    }
                }
                self.net.forward(m, rows, &mut sc);
                // Σ_t r̂ per segment, the pair's log-softmax, and ∂L/∂R onto every step; per
                // pair in f64 (segment returns of tens, where f32 keeps only ~1e-6 of p).
                for (j, &i) in chunk.iter().enumerate() {
                    let y = data[i].label.target().expect("Skip labels are dropped before training");
                    let seg = |k: usize| (2 * j + k) * len..(2 * j + k + 1) * len;
                    let ret = |k: usize| sc.r[seg(k)].iter().map(|&v| v as f64).sum::<f64>();
                    let (r0, r1) = (ret(0), ret(1));
                    let top = r0.max(r1);
                    let lse = top + ((r0 - top).exp() + (r1 - top).exp()).ln();
                    let (lp0, lp1) = (r0 - lse, r1 - lse);
                    loss -= (1.0 - y) * lp0 + y * lp1;
                    if y != 0.5 && ((r1 > r0) == (y > 0.5)) {
                        stats.right[m] += 1;
                    }
                    let d = [(lp0.exp() - (1.0 - y)) / b, (lp1.exp() - y) / b];
                    for (k, dk) in d.into_iter().enumerate() {
                        let dk = dk as f32;
                        // Through the tanh: dL/du = dL/dr̂ · (1 − r̂²).
                        sc.r[seg(k)].iter_mut().for_each(|r| *r = dk * (1.0 - *r * *r));
                    }
                }
                self.backward(m, rows, &mut sc);
            }
            stats.loss += loss / b;
        }
        self.scratch = sc;
        stats
    }

    /// Accumulates the chunk's gradients from dL/du in `sc.r` (the head's pre-tanh output).
    fn backward(&mut self, m: usize, rows: usize, sc: &mut Scratch) {
        let net = &self.net.members[m];
        let grads = &mut self.grads;
        let depth = net.trunk.len();
        net.head.backward(&sc.h[depth], &sc.r, rows, grads, Some(&mut sc.dh));
        for l in (0..depth).rev() {
            // sc.h[l + 1] is layer l's LeakyReLU output.
            leaky_relu_back(&mut sc.dh, &sc.h[l + 1]);
            let want_dx = l > 0 || net.encoders.is_some();
            net.trunk[l].backward(&sc.h[l], &sc.dh, rows, grads, want_dx.then_some(&mut sc.dx));
            if want_dx {
                std::mem::swap(&mut sc.dh, &mut sc.dx);
            }
        }
        if let Some([se, ae]) = &net.encoders {
            // Split dL/d[z_s, z_a] row by row, through each encoder's LeakyReLU.
            let (mut ds, mut da) = (Vec::with_capacity(rows * se.out), Vec::with_capacity(rows * ae.out));
            for row in sc.dh.chunks_exact(se.out + ae.out) {
                ds.extend_from_slice(&row[..se.out]);
                da.extend_from_slice(&row[se.out..]);
            }
            leaky_relu_back(&mut ds, &sc.hs);
            leaky_relu_back(&mut da, &sc.ha);
            se.backward(&sc.obs, &ds, rows, grads, None);
            ae.backward(&sc.act, &da, rows, grads, None);
        }
    }
}
