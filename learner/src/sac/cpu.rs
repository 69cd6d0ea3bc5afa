//! SAC's update (`sac.rs`) on the CPU with the forward and backward passes written out: the
//! same function, term for term, over the same parameter tensors, in place.
//!
//! Why: at the quick preset's shapes (2 × 256 networks, batch 256) a libtorch update is ~400
//! ops, and about half its time is dispatch, allocation, autograd bookkeeping and the
//! optimiser's ~8 ops per parameter, not arithmetic (`reed-bench sac-update`). Here an update
//! is ~45 GEMM calls on MKL (the kernel `torch.mm` runs, `blas.rs`) and a few loops. The
//! parameters, the target critic and Adam's moments stay the VarStores' and `Optim`'s own
//! tensors, read and written through their data pointers, so acting, checkpoints, the critic
//! reset and the libtorch path all see one set of weights. `learner/tests/sac_cpu.rs` checks
//! the losses, every updated parameter and moment against the libtorch update.
//!
//! With `device.precision = "bf16-matmul"` every product's inputs are rounded to bfloat16
//! (weights once per binding) and MKL's `gemm_bf16bf16f32` multiplies them on AMX with f32
//! accumulation and output; libtorch's bf16 path also rounds each product's output to bf16.
//!
//! One update, for a batch (s, a, r, s', d) and noise ε, ε̃ (drawn from libtorch's generator
//! exactly as the libtorch update draws them, so a seed is the same run on either path):
//!
//!   a' = tanh(μ(s') + σ(s')·ε),   y = r + γ·d·(min(Q̄₁, Q̄₂)(s', a') − α·log π(a'|s'))
//!   L_Q = mean((Q₁(s, a) − y)²) + mean((Q₂(s, a) − y)²)                       → Adam on Q
//!   ã = tanh(μ(s) + σ(s)·ε̃),      L_π = mean(α·log π(ã|s) − min(Q₁, Q₂)(s, ã))  → Adam on π
//!   L_α = mean(α·(−log π(ã|s) − H̄))                                           → Adam on log α
//!   θ̄ ← τ·θ + (1 − τ)·θ̄  every `critic_target_update_frequency` steps

use std::f64::consts::LN_2;

use tch::{Tensor, nn};

use reed_common::config::Precision;

use super::{Batch, Sac, UpdateStats};
use crate::blas::{BoundLinear, gemm, gemm_bf16, tensor_f32, to_bf16, view};

// `view`'s contract holds here: the update runs no libtorch op on a tensor while a view of it
// lives (the critics' threads only read their weights' slices and write their own buffers);
// `Optim::step_with` and the soft update write only after the views of the step they follow
// (each net's `Layers`) are dropped.

/// Layer k's weight and bias gradients, in their layout.
struct LayerGrad {
    w: Vec<f32>,
    b: Vec<f32>,
}

/// A `nets::Mlp` bound to its VarStore's tensors: linear layers with ReLU between them.
struct Mlp {
    layers: Vec<BoundLinear>,
    /// `bf16-matmul`: each weight rounded to bfloat16 once at binding (the products' inputs),
    /// the weights themselves staying f32.
    w_bf16: Option<Vec<Vec<u16>>>,
}

/// A net's layers as slices of its tensors: what a forward or a backward pass reads. The two
/// critics' passes may run on two threads, and a `Tensor` is not `Sync`; its data is. Taken
/// after the last write to the tensors and dropped before the next (`view`'s contract).
struct Layers<'t> {
    layers: Vec<LayerView<'t>>,
    bf16: bool,
}

struct LayerView<'t> {
    w: &'t [f32],
    b: &'t [f32],
    /// The weight rounded to bfloat16 (`bf16-matmul`).
    w16: Option<&'t [u16]>,
    inp: usize,
    out: usize,
}

/// C = op(A)·op(B) + β·C in the run's precision: f32, or A and B rounded to bfloat16 with f32
/// accumulation and output (B's rounding given in `b16` when it is cached).
#[allow(clippy::too_many_arguments)]
fn product(
    bf16: bool,
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b16: Option<&[u16]>,
    b_t: bool,
    beta: f32,
    c: &mut [f32],
) {
    if !bf16 {
        return gemm(m, k, n, a, a_t, b, b_t, beta, c);
    }
    thread_local! {
        /// The roundings of A and B, reused from product to product.
        static SCRATCH: std::cell::RefCell<(Vec<u16>, Vec<u16>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    }
    SCRATCH.with_borrow_mut(|(a16, b_own)| {
        to_bf16(a, a16);
        let b16 = match b16 {
            Some(b16) => b16,
            None => {
                to_bf16(b, b_own);
                b_own
            }
        };
        gemm_bf16(m, k, n, a16, a_t, b16, b_t, beta, c)
    })
}

/// What a forward pass keeps for its backward pass: each layer's input (the ReLU outputs).
struct Tape {
    inputs: Vec<Vec<f32>>,
}

impl Mlp {
    fn bind(vs: &nn::VarStore, prefix: &str, precision: Precision) -> Mlp {
        let vars = vs.variables();
        let layers = (0..)
            .map_while(|k| {
                // A `nets::Mlp`'s linear layers are `{prefix}.{2k}`.
                BoundLinear::bind(&vars, &format!("{prefix}.{}", 2 * k))
            })
            .collect::<Vec<_>>();
        assert!(!layers.is_empty(), "no layers `{prefix}.*`");
        let w_bf16 = (precision == Precision::Bf16Matmul).then(|| {
            layers
                .iter()
                .map(|l| {
                    let mut h = Vec::new();
                    to_bf16(view(&l.w), &mut h);
                    h
                })
                .collect()
        });
        Mlp { layers, w_bf16 }
    }

    /// The layers' weights as they stand, for passes.
    fn layers(&self) -> Layers<'_> {
        let layers = self
            .layers
            .iter()
            .enumerate()
            .map(|(k, l)| LayerView {
                w: view(&l.w),
                b: view(&l.b),
                w16: self.w_bf16.as_ref().map(|w| w[k].as_slice()),
                inp: l.inp,
                out: l.out,
            })
            .collect();
        Layers { layers, bf16: self.w_bf16.is_some() }
    }

    /// The gradient of parameter `name` in `grads` (from [`Layers::backward`]), if it is this net's.
    fn grad_of<'g>(&self, grads: &'g [LayerGrad], name: &str) -> Option<&'g [f32]> {
        self.layers.iter().zip(grads).find_map(|(l, g)| {
            if l.w_name == name {
                Some(g.w.as_slice())
            } else if l.b_name == name {
                Some(g.b.as_slice())
            } else {
                None
            }
        })
    }
}

impl Layers<'_> {
    /// y (b × out) for x (b × in); with `keep`, the tape for [`Layers::backward`].
    fn forward(&self, x: Vec<f32>, b: usize, keep: bool) -> (Vec<f32>, Tape) {
        let mut tape = Tape { inputs: Vec::with_capacity(if keep { self.layers.len() } else { 0 }) };
        let mut h = x;
        for (k, l) in self.layers.iter().enumerate() {
            // addmm as libtorch's linear runs it: the bias broadcast into the output, then
            // y ← x·Wᵀ + y.
            let mut y = Vec::with_capacity(b * l.out);
            for _ in 0..b {
                y.extend_from_slice(l.b);
            }
            product(self.bf16, b, l.inp, l.out, &h, false, l.w, l.w16, true, 1.0, &mut y);
            if k + 1 < self.layers.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            if keep {
                tape.inputs.push(h);
            }
            h = y;
        }
        (h, tape)
    }

    /// Backpropagates dy (b × out): each layer's gradients if `grads`, and dL/dx if `want_dx`.
    fn backward(
        &self,
        tape: &Tape,
        mut dh: Vec<f32>,
        b: usize,
        grads: bool,
        want_dx: bool,
    ) -> (Vec<LayerGrad>, Vec<f32>) {
        let mut out = Vec::new();
        for (k, l) in self.layers.iter().enumerate().rev() {
            let x = &tape.inputs[k];
            if grads {
                let mut w = vec![0.0; l.out * l.inp];
                product(self.bf16, l.out, b, l.inp, &dh, true, x, None, false, 0.0, &mut w);
                let mut bg = vec![0.0; l.out];
                for row in dh.chunks_exact(l.out) {
                    bg.iter_mut().zip(row).for_each(|(g, d)| *g += d);
                }
                out.push(LayerGrad { w, b: bg });
            }
            if k == 0 && !want_dx {
                return (reversed(out), Vec::new());
            }
            let mut dx = vec![0.0; b * l.inp];
            product(self.bf16, b, l.out, l.inp, &dh, false, l.w, l.w16, false, 0.0, &mut dx);
            if k > 0 {
                // Through the ReLU that made this layer's input: zero where it was zero.
                // (A select, not a branch: it vectorises.)
                dx.iter_mut().zip(x).for_each(|(d, &v)| *d = if v > 0.0 { *d } else { 0.0 });
            }
            dh = dx;
        }
        (reversed(out), dh)
    }
}

/// `a` and `b`, on two threads when `apart` (each with its products on one MKL thread, as the
/// caller's are then), else one after the other. On one thread and apart the two give the
/// same bits: the twin critics' passes, which read only their own weights and write only
/// their own buffers, are the same update whether they have one core or two, and whatever
/// else holds the cores.
fn both<A: Send, B: Send>(apart: bool, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    if !apart {
        return (a(), b());
    }
    std::thread::scope(|scope| {
        let second = scope.spawn(|| {
            crate::blas::set_thread_local_threads(1);
            b()
        });
        let first = a();
        (first, second.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
    })
}

/// `nets::DoubleQ`'s two critics, `Q1` and `Q2`, bound to `vs`.
fn double_q(vs: &nn::VarStore, precision: Precision) -> [Mlp; 2] {
    [Mlp::bind(vs, "Q1", precision), Mlp::bind(vs, "Q2", precision)]
}

fn reversed(mut v: Vec<LayerGrad>) -> Vec<LayerGrad> {
    v.reverse();
    v
}

/// [s, a] row by row: the critics' input.
fn concat(s: &[f32], od: usize, a: &[f32], ad: usize, b: usize) -> Vec<f32> {
    let mut x = Vec::with_capacity(b * (od + ad));
    for i in 0..b {
        x.extend_from_slice(&s[i * od..(i + 1) * od]);
        x.extend_from_slice(&a[i * ad..(i + 1) * ad]);
    }
    x
}

/// torch's softplus (β 1, threshold 20).
fn softplus(z: f32) -> f32 {
    if z > 20.0 { z } else { z.exp().ln_1p() }
}

/// Its derivative, as torch's backward computes it.
fn softplus_grad(z: f32) -> f32 {
    if z > 20.0 {
        1.0
    } else {
        let e = z.exp();
        e / (e + 1.0)
    }
}

/// `Actor::sample_with_noise` on the trunk's output `[b, 2A]` (mean, raw log-std), and what
/// its backward pass needs.
struct Sample {
    action: Vec<f32>,
    log_prob: Vec<f32>,
    /// Pre-squash x = μ + σ·ε, σ, and tanh of the raw log-std.
    x: Vec<f32>,
    std: Vec<f32>,
    tanh_raw: Vec<f32>,
}

fn sample(out: &[f32], noise: &[f32], b: usize, ad: usize, (lo, hi): (f64, f64)) -> Sample {
    let (half_range, lo) = ((0.5 * (hi - lo)) as f32, lo as f32);
    let half_ln_2pi = (0.5 * (2.0 * std::f64::consts::PI).ln()) as f32;
    let n = b * ad;
    let (mut action, mut x, mut std, mut tanh_raw) =
        (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    let mut log_prob = Vec::with_capacity(b);
    for i in 0..b {
        let (mu, raw) = out[i * 2 * ad..(i + 1) * 2 * ad].split_at(ad);
        let mut lp = 0.0f32;
        for j in 0..ad {
            let e = noise[i * ad + j];
            let t = raw[j].tanh();
            let log_std = (t + 1.0) * half_range + lo;
            let s = log_std.exp();
            let xj = mu[j] + s * e;
            let normal_lp = -(e * e) * 0.5 - log_std - half_ln_2pi;
            let log_det = (softplus(-xj * 2.0) + xj - LN_2 as f32) * -2.0;
            lp += normal_lp - log_det;
            action.push(xj.tanh());
            x.push(xj);
            std.push(s);
            tanh_raw.push(t);
        }
        log_prob.push(lp);
    }
    Sample { action, log_prob, x, std, tanh_raw }
}

/// dL/d(trunk output) from dL/d(action) and dL/d(log π) (per row).
fn sample_backward(
    s: &Sample,
    noise: &[f32],
    d_action: &[f32],
    d_log_prob: &[f32],
    b: usize,
    ad: usize,
    (lo, hi): (f64, f64),
) -> Vec<f32> {
    let half_range = (0.5 * (hi - lo)) as f32;
    let mut d_out = vec![0.0; b * 2 * ad];
    for i in 0..b {
        let dlp = d_log_prob[i];
        for j in 0..ad {
            let k = i * ad + j;
            let a = s.action[k];
            // log π = Σ (−ε²/2 − log σ − ½ln 2π) − Σ −2(softplus(−2x) + x − ln 2)
            let dlp_dx = 2.0 * (1.0 - 2.0 * softplus_grad(-s.x[k] * 2.0));
            let dx = d_action[k] * (1.0 - a * a) + dlp * dlp_dx;
            let d_log_std = -dlp + dx * s.std[k] * noise[k];
            d_out[i * 2 * ad + j] = dx;
            d_out[i * 2 * ad + ad + j] = d_log_std * half_range * (1.0 - s.tanh_raw[k] * s.tanh_raw[k]);
        }
    }
    d_out
}

/// One SAC update on the CPU (`Sac::update` dispatches here); `noise_actor` is `Some` at the
/// steps the actor updates. With `sac.critics_apart` the twin critics' passes (and the actor's
/// two forward passes) run on two threads ([`both`]): the same update, bit for bit.
pub fn update(sac: &mut Sac, batch: &Batch, step: u64, noise: &Tensor, noise_actor: Option<&Tensor>) -> UpdateStats {
    let cfg = sac.cfg.clone();
    let apart = sac.critics_apart;
    let (od, ad) = (cfg.obs_dim as usize, cfg.act_dim as usize);
    let b = batch.obs.size()[0] as usize;
    let (s, a, r, s2, not_done) =
        (view(&batch.obs), view(&batch.action), view(&batch.reward), view(&batch.next_obs), view(&batch.not_done));
    let p = cfg.precision;
    let actor = Mlp::bind(&sac.actor_vs, "trunk", p);
    let critic = double_q(&sac.critic_vs, p);
    let target = double_q(&sac.target_vs, p);
    let alpha = view(&sac.log_alpha)[0].exp();
    // Apart, this thread's products run on one MKL thread too, as the other's do ([`both`]).
    let one_thread = apart.then(crate::blas::one_thread_here);
    let (eps, eps_actor) = (view(noise), noise_actor.map(view));

    // a' ~ π(·|s') for the target and, at the actor's steps, ã ~ π(·|s) for L_π: nothing
    // steps the actor before its backward pass, so both forward passes can come first.
    let actor_w = actor.layers();
    let ((out2, _), actor_pass) = both(
        apart,
        || actor_w.forward(s2.to_vec(), b, false),
        || eps_actor.map(|_| actor_w.forward(s.to_vec(), b, true)),
    );

    // y = r + γ·d·(min(Q̄₁, Q̄₂)(s', a') − α·log π(a'|s'))
    let next = sample(&out2, eps, b, ad, cfg.log_std_bounds);
    let (q1t, q2t) = {
        let x2 = concat(s2, od, &next.action, ad, b);
        let target_w = [target[0].layers(), target[1].layers()];
        let pass = |q: &Layers| q.forward(x2.clone(), b, false).0;
        both(apart, || pass(&target_w[0]), || pass(&target_w[1]))
    };
    let gamma = cfg.discount as f32;
    let y: Vec<f32> =
        (0..b).map(|i| r[i] + not_done[i] * gamma * (q1t[i].min(q2t[i]) - alpha * next.log_prob[i])).collect();

    // L_Q = mean((Q₁(s, a) − y)²) + mean((Q₂(s, a) − y)²)
    let ((loss1, grads1), (loss2, grads2)) = {
        let x = concat(s, od, a, ad, b);
        let critic_w = [critic[0].layers(), critic[1].layers()];
        let pass = |q: &Layers| {
            let (qv, tape) = q.forward(x.clone(), b, true);
            let loss = qv.iter().zip(&y).map(|(q, y)| f64::from(q - y).powi(2)).sum::<f64>() / b as f64;
            let dq: Vec<f32> = qv.iter().zip(&y).map(|(q, y)| 2.0 * (q - y) / b as f32).collect();
            (loss, q.backward(&tape, dq, b, true, false).0)
        };
        both(apart, || pass(&critic_w[0]), || pass(&critic_w[1]))
    };
    let critic_grads = [grads1, grads2];
    sac.critic_opt.step_with(|name| {
        critic.iter().zip(&critic_grads).find_map(|(q, g)| q.grad_of(g, name)).expect("a critic parameter")
    });
    let mut stats = UpdateStats { critic_loss: loss1 + loss2, ..Default::default() };

    // The critic just stepped (in bf16 its cached roundings are stale).
    let critic = if p == Precision::Bf16Matmul { double_q(&sac.critic_vs, p) } else { critic };
    if let (Some(eps), Some((out, actor_tape))) = (eps_actor, actor_pass) {
        // L_π = mean(α·log π(ã|s) − min(Q₁, Q₂)(s, ã)), through the critic just stepped.
        let smp = sample(&out, eps, b, ad, cfg.log_std_bounds);
        let bf = b as f32;
        let (actor_loss, dx1, dx2) = {
            let x = concat(s, od, &smp.action, ad, b);
            let critic_w = [critic[0].layers(), critic[1].layers()];
            let forward = |q: &Layers| q.forward(x.clone(), b, true);
            let ((q1, tape1), (q2, tape2)) = both(apart, || forward(&critic_w[0]), || forward(&critic_w[1]));
            let actor_loss =
                (0..b).map(|i| f64::from(alpha * smp.log_prob[i] - q1[i].min(q2[i]))).sum::<f64>() / b as f64;
            // torch.minimum's gradient: to the smaller input, halved between equal ones.
            let (mut dq1, mut dq2) = (vec![0.0; b], vec![0.0; b]);
            for i in 0..b {
                let g = -1.0 / bf;
                match q1[i].partial_cmp(&q2[i]) {
                    Some(std::cmp::Ordering::Less) => dq1[i] = g,
                    Some(std::cmp::Ordering::Greater) => dq2[i] = g,
                    _ => (dq1[i], dq2[i]) = (g / 2.0, g / 2.0),
                }
            }
            let ((_, dx1), (_, dx2)) = both(
                apart,
                || critic_w[0].backward(&tape1, dq1, b, false, true),
                || critic_w[1].backward(&tape2, dq2, b, false, true),
            );
            (actor_loss, dx1, dx2)
        };
        let d_action: Vec<f32> = (0..b)
            .flat_map(|i| (od..od + ad).map(move |j| (i, j)))
            .map(|(i, j)| {
                let k = i * (od + ad) + j;
                dx1[k] + dx2[k]
            })
            .collect();
        let d_log_prob = vec![alpha / bf; b];
        let d_out = sample_backward(&smp, eps, &d_action, &d_log_prob, b, ad, cfg.log_std_bounds);
        let (actor_grads, _) = actor_w.backward(&actor_tape, d_out, b, true, false);
        drop(actor_w);
        sac.actor_opt.step_with(|name| actor.grad_of(&actor_grads, name).expect("an actor parameter"));
        stats.actor_loss = Some(actor_loss);
        let mean_log_prob = smp.log_prob.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
        stats.entropy = Some(-mean_log_prob);
        if cfg.learnable_temperature {
            // L_α = α·mean(−log π − H̄); dL_α/d log α = L_α (α = exp(log α)).
            let target_entropy = -(cfg.act_dim as f64);
            let alpha_loss = f64::from(alpha) * (-mean_log_prob - target_entropy);
            let grad = [alpha_loss as f32];
            sac.alpha_opt.step_with(|_| &grad);
            stats.alpha_loss = Some(alpha_loss);
        }
    }
    drop(one_thread);
    if step.is_multiple_of(cfg.critic_target_update_frequency) {
        soft_update(&critic, &target, cfg.tau);
        stats.target_updated = true;
    }
    stats.alpha = f64::from(view(&sac.log_alpha)[0].exp());
    stats
}

/// θ̄ ← τ·θ + (1 − τ)·θ̄, as `nets::soft_update` computes it in f32.
fn soft_update(source: &[Mlp; 2], target: &[Mlp; 2], tau: f64) {
    let (tau, keep) = (tau as f32, (1.0 - tau) as f32);
    for (s, t) in source.iter().zip(target) {
        for (ls, lt) in s.layers.iter().zip(&t.layers) {
            for (src, dst) in [(&ls.w, &lt.w), (&ls.b, &lt.b)] {
                // SAFETY: source and target are different VarStores' tensors; no view of the
                // target is alive here.
                let dst = unsafe { tensor_f32(dst) };
                dst.iter_mut().zip(view(src)).for_each(|(t, s)| *t = s * tau + *t * keep);
            }
        }
    }
}

/// The actor bound once to its tensors for acting: what `Sac::act` runs on the CPU with the
/// `auto` engine in f32, one env step's draw without libtorch's ~20 ops.
///
/// `Actor::sample_action` and `Actor::mean_action` for one observation, their values to the
/// bit (`tests/policy_parity.rs`): the trunk through the MKL calls libtorch's `addmm` makes,
/// the tanh and exp VML's as libtorch's float kernels call them (`blas::tanh`, `blas::exp`),
/// every other elementwise op rounded to f32 where libtorch's is, and the noise drawn from
/// libtorch's generator as `randn_like` draws it. (One difference outside finite numbers: the
/// trunk's ReLU maps NaN to 0 where libtorch's keeps it.) The tensors are shared, not copied,
/// and every write to them is in place (the optimisers, `load_vars`'s `copy_`), so a draw
/// always acts with the weights they hold.
pub struct ActingPolicy {
    trunk: Mlp,
    obs_dim: usize,
    act_dim: usize,
    log_std_bounds: (f64, f64),
}

impl ActingPolicy {
    pub fn bind(sac: &Sac) -> ActingPolicy {
        ActingPolicy {
            trunk: Mlp::bind(&sac.actor_vs, "trunk", Precision::F32),
            obs_dim: sac.cfg.obs_dim as usize,
            act_dim: sac.cfg.act_dim as usize,
            log_std_bounds: sac.cfg.log_std_bounds,
        }
    }

    /// tanh(μ(s) + σ(s)·ε) with ε ~ N(0, 1) from libtorch's generator (`sample`), or tanh(μ(s)).
    pub fn act(&self, obs: &[f32], sample: bool) -> Vec<f32> {
        assert_eq!(obs.len(), self.obs_dim, "one observation");
        let ad = self.act_dim;
        let (out, _) = self.trunk.layers().forward(obs.to_vec(), 1, false);
        let (mu, raw) = out.split_at(ad);
        let mut x = mu.to_vec();
        if sample {
            // log σ = lo + ½(hi − lo)·(tanh(raw) + 1), op by op as `Actor::gaussian`.
            let (lo, hi) = self.log_std_bounds;
            let (half_range, lo) = ((0.5 * (hi - lo)) as f32, lo as f32);
            let mut std = raw.to_vec();
            crate::blas::tanh(&mut std);
            std.iter_mut().for_each(|v| *v = (*v + 1.0) * half_range + lo);
            crate::blas::exp(&mut std);
            let noise =
                Vec::<f32>::try_from(Tensor::randn([1, ad as i64], (tch::Kind::Float, tch::Device::Cpu)).view([-1]))
                    .expect("f32 noise");
            x.iter_mut().zip(std.iter().zip(&noise)).for_each(|(x, (s, e))| *x += s * e);
        }
        crate::blas::tanh(&mut x);
        x
    }
}
