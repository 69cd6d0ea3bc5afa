//! PPO (Schulman et al. 2017) as stable-baselines3 runs it under B-Pref's PrefPPO, with the
//! paper's Table 4 numbers: clip 0.2, GAE λ 0.92, γ 0.99, no entropy bonus, Adam.
//!
//! The policy is SB3's `MlpPolicy` for a continuous action space: separate policy and value
//! MLPs (3 × 256, tanh, orthogonal init with gains √2, 0.01 for the action mean and 1 for the
//! value), a state-independent log-std starting at 0, observations normalised by running
//! statistics (`VecNormalize(norm_reward=False)`: clip ±10). The env gets the Gaussian draw
//! clipped into [−1, 1]; the log-probability is of the draw.
//!
//! One update, on a round's rollout (every env's consecutive steps, drawn from π_old):
//!
//!   δ_t = r_t + γ·(1 − term_t)·V(s'_t) − V(s_t)
//!   A_t = δ_t + γλ·(1 − end_t)·A_{t+1}            (per env; A = 0 past its last step)
//!   R_t = A_t + V(s_t)
//!   per epoch, per shuffled minibatch:
//!     ρ = exp(log π(a|s) − log π_old(a|s)),      Â = (A − mean A) / (std A + 1e-8)
//!     L = −mean(min(ρÂ, clip(ρ, 1 ± ε)·Â)) + c_V·mean((R − V(s))²) − c_H·mean(H[π(·|s)])
//!     gradient norm clipped to 0.5, Adam (ε 1e-5)
//!
//! A time limit (`end` without `term`) bootstraps from V(s'), as SB3 does for truncations.

use std::collections::BTreeMap;

use rand::Rng;
use rand::seq::SliceRandom;
use reed_common::policy::{OBS_NORM_CLIP, OBS_NORM_EPS};
use tch::nn::{self, Init, LinearConfig, Module};
use tch::{Device, Kind, Tensor};

use crate::nets::tensors_to_safetensors;
use crate::optim::Optim;
use crate::saveable::{Saveable, StateError, load_optimiser, load_vars, vars, with_prefix};

mod defaults;
pub use defaults::ppo_config;

#[derive(Debug, Clone, PartialEq)]
pub struct PpoConfig {
    pub obs_dim: i64,
    pub act_dim: i64,
    pub lr: f64,
    pub batch_size: usize,
    /// Environments per round over all actors, and steps of each per round.
    pub n_envs: usize,
    pub rollout: usize,
    pub epochs: usize,
    pub unsup_epochs: usize,
    pub clip: f64,
    pub gae_lambda: f64,
    pub discount: f64,
    pub ent_coef: f64,
    pub vf_coef: f64,
    pub max_grad_norm: f64,
    pub hidden_dim: i64,
    pub hidden_depth: usize,
    pub normalize_obs: bool,
}

impl PpoConfig {
    /// Steps in a full round.
    pub fn round_steps(&self) -> usize {
        self.n_envs * self.rollout
    }
}

/// Generalised advantage estimates and returns for one env's consecutive steps.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    terminal: &[bool],
    episode_end: &[bool],
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut adv = vec![0.0f32; n];
    let mut next_adv = 0.0f64;
    for t in (0..n).rev() {
        let bootstrap = if terminal[t] { 0.0 } else { next_values[t] as f64 };
        let delta = rewards[t] as f64 + gamma * bootstrap - values[t] as f64;
        // A new episode follows an ended one: its advantage does not flow back.
        let carry = if episode_end[t] { 0.0 } else { next_adv };
        next_adv = delta + gamma * lambda * carry;
        adv[t] = next_adv as f32;
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// log N(x; μ, e^{log σ}) summed over the action dimensions: `[B]`.
pub fn gaussian_log_prob(mean: &Tensor, log_std: &Tensor, x: &Tensor) -> Tensor {
    let z = (x - mean) / log_std.exp();
    (z.square() * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float)
}

/// The diagonal Gaussian's entropy, per row: `[B]`.
pub fn gaussian_entropy(log_std: &Tensor, rows: i64) -> Tensor {
    let h = (log_std + 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln()).sum(Kind::Float);
    h.expand([rows], false)
}

/// PPO's clipped surrogate loss `−mean(min(ρÂ, clip(ρ, 1 − ε, 1 + ε)·Â))` and the fraction of
/// rows whose ratio was clipped.
pub fn clipped_surrogate(logp: &Tensor, old_logp: &Tensor, adv: &Tensor, clip: f64) -> (Tensor, f64) {
    let ratio = (logp - old_logp).exp();
    let unclipped = &ratio * adv;
    let clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * adv;
    let loss = -unclipped.min_other(&clipped).mean(Kind::Float);
    let frac = tch::no_grad(|| (&ratio - 1.0).abs().gt(clip).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]));
    (loss, frac)
}

/// SB3's `F.mse_loss(returns, values)` (no value clipping).
pub fn value_loss(values: &Tensor, returns: &Tensor) -> Tensor {
    (values - returns).square().mean(Kind::Float)
}

/// Per-dimension running mean and variance (SB3's `RunningMeanStd`, count starting at 1e-4).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObsNormalizer {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    count: f64,
}

impl ObsNormalizer {
    pub fn new(dim: usize) -> ObsNormalizer {
        ObsNormalizer { mean: vec![0.0; dim], var: vec![1.0; dim], count: 1e-4 }
    }

    /// Adds the rows of `x` (row-major, `dim` wide).
    pub fn update(&mut self, x: &[f32]) {
        let d = self.mean.len();
        let n = (x.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        for j in 0..d {
            let col = x.iter().skip(j).step_by(d).map(|&v| v as f64);
            let bm = col.clone().sum::<f64>() / n;
            let bv = col.map(|v| (v - bm).powi(2)).sum::<f64>() / n;
            let delta = bm - self.mean[j];
            let tot = self.count + n;
            self.mean[j] += delta * n / tot;
            self.var[j] = (self.var[j] * self.count + bv * n + delta * delta * self.count * n / tot) / tot;
        }
        self.count += n;
    }

    /// The statistics as actors receive them: f32 mean and variance.
    pub fn snapshot(&self) -> (Vec<f32>, Vec<f32>) {
        (self.mean.iter().map(|&m| m as f32).collect(), self.var.iter().map(|&v| v as f32).collect())
    }

    /// `clip((x − μ)/√(σ² + ε), ±10)` in f32, exactly as the actors' policy computes it.
    pub fn normalize(&self, x: &[f32]) -> Vec<f32> {
        let (mean, var) = self.snapshot();
        let inv: Vec<f32> = var.iter().map(|v| 1.0 / (v + OBS_NORM_EPS).sqrt()).collect();
        let d = mean.len();
        x.iter()
            .enumerate()
            .map(|(i, &v)| ((v - mean[i % d]) * inv[i % d]).clamp(-OBS_NORM_CLIP, OBS_NORM_CLIP))
            .collect()
    }
}

/// One env's steps of the current round, in order.
#[derive(Debug, Clone, Default)]
pub struct StreamSteps {
    pub obs: Vec<f32>,
    /// The Gaussian draws (before clipping).
    pub sample: Vec<f32>,
    /// What the env was given.
    pub action: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub true_reward: Vec<f32>,
    pub terminal: Vec<bool>,
    pub episode_end: Vec<bool>,
}

/// A round's rollout: the steps of every stream (env of an actor) since the last update.
#[derive(Debug, Clone, Default)]
pub struct Rollout {
    pub streams: BTreeMap<u32, StreamSteps>,
}

/// A rollout laid out flat: streams in order, each stream's steps consecutive.
#[derive(Debug, Clone, Default)]
pub struct FlatRollout {
    /// Every stream's steps, one stream after another.
    pub steps: StreamSteps,
    /// `(first row, rows)` of each stream.
    pub spans: Vec<(usize, usize)>,
}

impl StreamSteps {
    pub fn len(&self) -> usize {
        self.true_reward.len()
    }
    pub fn is_empty(&self) -> bool {
        self.true_reward.is_empty()
    }
    fn append(&mut self, other: &StreamSteps) {
        self.obs.extend_from_slice(&other.obs);
        self.sample.extend_from_slice(&other.sample);
        self.action.extend_from_slice(&other.action);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.true_reward.extend_from_slice(&other.true_reward);
        self.terminal.extend_from_slice(&other.terminal);
        self.episode_end.extend_from_slice(&other.episode_end);
    }
}

impl FlatRollout {
    pub fn len(&self) -> usize {
        self.steps.len()
    }
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

impl Rollout {
    pub fn len(&self) -> usize {
        self.streams.values().map(StreamSteps::len).sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn clear(&mut self) {
        self.streams.clear();
    }

    pub fn flatten(&self) -> FlatRollout {
        let mut f = FlatRollout::default();
        for s in self.streams.values() {
            f.spans.push((f.len(), s.len()));
            f.steps.append(s);
        }
        f
    }
}

/// What one update did (means over its minibatches).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpoStats {
    pub samples: usize,
    pub minibatches: usize,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    /// 1 − Var(R − V) / Var(R) over the rollout, before the update.
    pub explained_variance: f64,
    pub mean_reward: f64,
}

/// Linear layers named `{2k}` with tanh between them, as SB3's `nn.Sequential` extractor + head.
#[derive(Debug)]
struct TanhMlp {
    layers: Vec<nn::Linear>,
}

impl TanhMlp {
    fn new(p: &nn::Path, input: i64, hidden: i64, depth: usize, output: i64, out_gain: f64) -> TanhMlp {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, depth));
        dims.push(output);
        let last = dims.len() - 2;
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(k, d)| {
                let gain = if k == last { out_gain } else { std::f64::consts::SQRT_2 };
                let cfg =
                    LinearConfig { ws_init: Init::Orthogonal { gain }, bs_init: Some(Init::Const(0.0)), bias: true };
                nn::linear(p / (2 * k).to_string(), d[0], d[1], cfg)
            })
            .collect();
        TanhMlp { layers }
    }
}

impl Module for TanhMlp {
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.layers[0].forward(x);
        for l in &self.layers[1..] {
            h = l.forward(&h.tanh());
        }
        h
    }
}

pub struct Ppo {
    pub cfg: PpoConfig,
    pub vs: nn::VarStore,
    pi: TanhMlp,
    vf: TanhMlp,
    log_std: Tensor,
    pub opt: Optim,
    pub obs_norm: ObsNormalizer,
    device: Device,
    /// The policy file's self-description (`reed_common::policy::ActorHeader`), built once:
    /// it goes with every policy update.
    /// What the policy file says of itself (`reed_common::policy::ActorHeader`).
    actor_header: reed_common::policy::ActorHeader,
}

impl Ppo {
    pub fn new(cfg: PpoConfig, device: Device) -> Ppo {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let (h, d) = (cfg.hidden_dim, cfg.hidden_depth);
        let pi = TanhMlp::new(&(&root / "pi"), cfg.obs_dim, h, d, cfg.act_dim, 0.01);
        let vf = TanhMlp::new(&(&root / "vf"), cfg.obs_dim, h, d, 1, 1.0);
        let log_std = root.var("log_std", &[cfg.act_dim], Init::Const(0.0));
        let opt = Optim::adam_eps(&vs, cfg.lr, (0.9, 0.999), 1e-5);
        let obs_norm = ObsNormalizer::new(cfg.obs_dim as usize);
        let actor_header = reed_common::policy::ActorHeader {
            kind: reed_common::policy::ActorKind::Ppo { obs_norm: cfg.normalize_obs },
            obs_dim: cfg.obs_dim as usize,
            act_dim: cfg.act_dim as usize,
            hidden: cfg.hidden_dim as usize,
            depth: cfg.hidden_depth,
            task: None,
            reed_commit: None,
        };
        Ppo { cfg, vs, pi, vf, log_std, opt, obs_norm, device, actor_header }
    }

    /// Names the run's task and the build's commit in the policy file's header (`task`,
    /// `reed_commit`).
    pub fn set_task(&mut self, task: &str, commit: &str) {
        (self.actor_header.task, self.actor_header.reed_commit) = (Some(task.to_string()), Some(commit.to_string()));
    }

    fn rows(&self, v: &[f32], width: i64) -> Tensor {
        Tensor::from_slice(v).view([-1, width]).to_device(self.device)
    }

    fn observe(&self, raw: &[f32]) -> Tensor {
        if self.cfg.normalize_obs {
            self.rows(&self.obs_norm.normalize(raw), self.cfg.obs_dim)
        } else {
            self.rows(raw, self.cfg.obs_dim)
        }
    }

    /// The policy actors act with: `pi.*`, `log_std`, and the observation statistics, with its
    /// description in the header.
    pub fn policy_weights(&self) -> Vec<u8> {
        let mut named: Vec<(String, Tensor)> =
            self.vs.variables().into_iter().filter(|(n, _)| n.starts_with("pi.") || n == "log_std").collect();
        if self.cfg.normalize_obs {
            let (mean, var) = self.obs_norm.snapshot();
            named.push(("obs_norm.mean".into(), Tensor::from_slice(&mean)));
            named.push(("obs_norm.var".into(), Tensor::from_slice(&var)));
        }
        tensors_to_safetensors(named, Some(self.actor_header.to_metadata())).expect("serialising f32 tensors")
    }

    /// The policy's mean μ(s) of raw observations (before clipping), without gradient.
    pub fn mean_action(&self, raw_obs: &[f32]) -> Vec<f32> {
        tch::no_grad(|| {
            let m = self.pi.forward(&self.observe(raw_obs)).view([-1]).to_device(Device::Cpu);
            Vec::<f32>::try_from(m).expect("f32")
        })
    }

    /// The log-std vector.
    pub fn log_std(&self) -> Vec<f32> {
        Vec::<f32>::try_from(self.log_std.detach().to_device(Device::Cpu)).expect("f32")
    }

    /// V(s) of raw observations, without gradient.
    pub fn values(&self, raw_obs: &[f32]) -> Vec<f32> {
        tch::no_grad(|| {
            let v = self.vf.forward(&self.observe(raw_obs)).view([-1]).to_device(Device::Cpu);
            Vec::<f32>::try_from(v).expect("f32")
        })
    }

    /// `epochs` passes over the rollout with `rewards` (one per row); then the observation
    /// statistics take in the rollout's observations, for the next round's policy.
    pub fn update(&mut self, r: &FlatRollout, rewards: &[f32], epochs: usize, rng: &mut impl Rng) -> PpoStats {
        let n = r.len();
        let ad = self.cfg.act_dim;
        let obs = self.observe(&r.steps.obs);
        let (values, next_values) = (self.values(&r.steps.obs), self.values(&r.steps.next_obs));
        let (mut adv, mut ret) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for &(s, len) in &r.spans {
            let e = s + len;
            let (a, g) = gae(
                &rewards[s..e],
                &values[s..e],
                &next_values[s..e],
                &r.steps.terminal[s..e],
                &r.steps.episode_end[s..e],
                self.cfg.discount,
                self.cfg.gae_lambda,
            );
            adv.extend(a);
            ret.extend(g);
        }
        let explained_variance = explained_variance(&values, &ret);
        let sample = self.rows(&r.steps.sample, ad);
        let old_logp = tch::no_grad(|| gaussian_log_prob(&self.pi.forward(&obs), &self.log_std, &sample));
        let (adv_t, ret_t) =
            (Tensor::from_slice(&adv).to_device(self.device), Tensor::from_slice(&ret).to_device(self.device));

        let mut order: Vec<i64> = (0..n as i64).collect();
        let (mut pl, mut vl, mut ent, mut kl, mut cf, mut batches) = (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
        for _ in 0..epochs {
            order.shuffle(rng);
            for chunk in order.chunks(self.cfg.batch_size) {
                let idx = Tensor::from_slice(chunk).to_device(self.device);
                let (o, a, old) =
                    (obs.index_select(0, &idx), sample.index_select(0, &idx), old_logp.index_select(0, &idx));
                let mut adv_b = adv_t.index_select(0, &idx);
                if chunk.len() > 1 {
                    adv_b = (&adv_b - adv_b.mean(Kind::Float)) / (adv_b.std(true) + 1e-8);
                }
                let logp = gaussian_log_prob(&self.pi.forward(&o), &self.log_std, &a);
                let (policy_loss, clip_frac) = clipped_surrogate(&logp, &old, &adv_b, self.cfg.clip);
                let v = self.vf.forward(&o).view([-1]);
                let v_loss = value_loss(&v, &ret_t.index_select(0, &idx));
                let entropy = gaussian_entropy(&self.log_std, chunk.len() as i64).mean(Kind::Float);
                let loss = &policy_loss + &v_loss * self.cfg.vf_coef - &entropy * self.cfg.ent_coef;
                self.opt.zero_grad();
                loss.backward();
                self.opt.clip_grad_norm(self.cfg.max_grad_norm);
                self.opt.step();
                // SB3's approx_kl: mean((ρ − 1) − log ρ).
                let log_ratio = tch::no_grad(|| &logp - &old);
                kl += tch::no_grad(|| (log_ratio.exp() - 1 - &log_ratio).mean(Kind::Float).double_value(&[]));
                pl += policy_loss.double_value(&[]);
                vl += v_loss.double_value(&[]);
                ent += entropy.double_value(&[]);
                cf += clip_frac;
                batches += 1;
            }
        }
        if self.cfg.normalize_obs {
            self.obs_norm.update(&r.steps.obs);
        }
        let m = batches.max(1) as f64;
        PpoStats {
            samples: n,
            minibatches: batches,
            policy_loss: pl / m,
            value_loss: vl / m,
            entropy: ent / m,
            approx_kl: kl / m,
            clip_fraction: cf / m,
            explained_variance,
            mean_reward: rewards.iter().map(|&x| x as f64).sum::<f64>() / n.max(1) as f64,
        }
    }
}

fn explained_variance(pred: &[f32], target: &[f32]) -> f64 {
    let var = |x: &mut dyn Iterator<Item = f64>, n: f64| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / n
    };
    let n = target.len() as f64;
    let vt = var(&mut target.iter().map(|&x| x as f64), n);
    if vt == 0.0 {
        return f64::NAN;
    }
    1.0 - var(&mut target.iter().zip(pred).map(|(&t, &p)| (t - p) as f64), n) / vt
}

/// The policy/value network and its optimiser (the observation statistics are not tensors:
/// the core's state carries them).
impl Saveable for Ppo {
    fn save(&self) -> Vec<(String, Tensor)> {
        let mut t = vars("ppo", &self.vs);
        t.extend(with_prefix("opt.ppo", self.opt.state()));
        t
    }
    fn restore(&mut self, all: &[(String, Tensor)]) -> Result<(), StateError> {
        load_vars("ppo", &mut self.vs, all)?;
        load_optimiser("opt.ppo", &mut self.opt, all)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computation() {
        // γ = 0.9, λ = 0.5, three steps, the episode ending (time limit) after the second.
        let (r, v, nv) = ([1.0f32, 2.0, 3.0], [0.5f32, 1.0, 1.5], [1.0f32, 4.0, 2.0]);
        let (adv, ret) = gae(&r, &v, &nv, &[false; 3], &[false, true, false], 0.9, 0.5);
        // δ₂ = 3 + 0.9·2 − 1.5 = 3.3;  A₂ = 3.3.
        // δ₁ = 2 + 0.9·4 − 1 = 4.6;  A₁ = 4.6 (the episode ended: nothing flows back).
        // δ₀ = 1 + 0.9·1 − 0.5 = 1.4;  A₀ = 1.4 + 0.45·4.6 = 3.47.
        let want = [3.47f32, 4.6, 3.3];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-5, "{adv:?}");
        }
        assert!((ret[0] - 3.97).abs() < 1e-5 && (ret[2] - 4.8).abs() < 1e-5, "{ret:?}");
        // A terminal step does not bootstrap: δ = r − V.
        let (adv, _) = gae(&[1.0], &[0.25], &[100.0], &[true], &[true], 0.99, 0.92);
        assert!((adv[0] - 0.75).abs() < 1e-6);
    }

    #[test]
    fn surrogate_and_value_losses_match_hand_computation() {
        // ρ = e^{logp − old}: 1.5 (clipped to 1.2 for a positive advantage), 0.5 (clipped to
        // 0.8, but min keeps the unclipped 0.5·2 = 1.0 vs 0.8·2 = 1.6 → 1.0), 1.0.
        let old = Tensor::from_slice(&[0.0f32, 0.0, 0.0]);
        let logp = Tensor::from_slice(&[1.5f32.ln(), 0.5f32.ln(), 0.0]);
        let adv = Tensor::from_slice(&[1.0f32, 2.0, -1.0]);
        let (loss, frac) = clipped_surrogate(&logp, &old, &adv, 0.2);
        // min(1.5, 1.2)·1 = 1.2; min(0.5·2, 0.8·2) = 1.0; min(−1, −1) = −1 → −mean = −1.2/3.
        assert!((loss.double_value(&[]) - (-(1.2 + 1.0 - 1.0) / 3.0)).abs() < 1e-6);
        assert!((frac - 2.0 / 3.0).abs() < 1e-6, "{frac}");
        // A negative advantage with ρ = 1.5: min(−1.5, −1.2) = −1.5 (the pessimistic bound).
        let (loss, _) = clipped_surrogate(
            &Tensor::from_slice(&[1.5f32.ln()]),
            &Tensor::from_slice(&[0.0f32]),
            &Tensor::from_slice(&[-1.0f32]),
            0.2,
        );
        assert!((loss.double_value(&[]) - 1.5).abs() < 1e-6);
        let vl = value_loss(&Tensor::from_slice(&[1.0f32, 2.0]), &Tensor::from_slice(&[0.0f32, 4.0]));
        assert!((vl.double_value(&[]) - 2.5).abs() < 1e-6);
    }

    #[test]
    fn gaussian_log_prob_and_entropy_match_closed_forms() {
        let mean = Tensor::from_slice(&[0.0f32, 1.0]).view([1, 2]);
        let log_std = Tensor::from_slice(&[0.0f32, 2.0f32.ln()]);
        let x = Tensor::from_slice(&[1.0f32, 2.0]).view([1, 2]);
        let c = 0.5 * (2.0 * std::f64::consts::PI).ln();
        // dim 0: −0.5 − c; dim 1: −0.5·(1/2)² − ln 2 − c.
        let want = -0.5 - c - 0.125 - 2f64.ln() - c;
        assert!((gaussian_log_prob(&mean, &log_std, &x).double_value(&[0]) - want).abs() < 1e-5);
        let h = gaussian_entropy(&log_std, 3);
        assert_eq!(h.size(), [3]);
        assert!((h.double_value(&[1]) - (2.0 * (0.5 + c) + 2f64.ln())).abs() < 1e-5);
    }

    #[test]
    fn normalizer_tracks_mean_and_variance_like_sb3() {
        let mut n = ObsNormalizer::new(2);
        n.update(&[1.0, 10.0, 3.0, 10.0]);
        // Batch mean (2, 10), var (1, 0); with the 1e-4 prior count.
        assert!((n.mean[0] - 2.0 * 2.0 / 2.0001).abs() < 1e-9);
        let z = n.normalize(&[n.mean[0] as f32, 1e6]);
        assert!(z[0].abs() < 1e-6 && z[1] == OBS_NORM_CLIP, "{z:?}");
    }

    #[test]
    fn an_update_improves_the_surrogate_toward_positive_advantages() {
        // One state; draws above the mean get reward 1, below get 0: the mean must move up.
        tch::manual_seed(0);
        let cfg = PpoConfig {
            obs_dim: 1,
            act_dim: 1,
            lr: 3e-3,
            batch_size: 64,
            n_envs: 1,
            rollout: 256,
            epochs: 10,
            unsup_epochs: 10,
            clip: 0.2,
            gae_lambda: 0.92,
            discount: 0.0,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_dim: 16,
            hidden_depth: 2,
            normalize_obs: false,
        };
        let mut ppo = Ppo::new(cfg, Device::Cpu);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let policy = reed_common::policy::Policy::from_safetensors(&ppo.policy_weights()).unwrap();
        let mut mean0 = [0.0f32];
        policy.draw(&[0.5], None, &mut mean0).unwrap();
        let mut s = StreamSteps::default();
        for _ in 0..256 {
            let e: f32 = rng.random_range(-2.0..2.0);
            s.obs.push(0.5);
            s.next_obs.push(0.5);
            s.sample.push(mean0[0] + e);
            s.action.push((mean0[0] + e).clamp(-1.0, 1.0));
            s.true_reward.push(if e > 0.0 { 1.0 } else { 0.0 });
            s.terminal.push(true);
            s.episode_end.push(true);
        }
        let mut r = Rollout::default();
        r.streams.insert(0, s);
        let flat = r.flatten();
        let stats = ppo.update(&flat, &flat.steps.true_reward.clone(), 10, &mut rng);
        assert_eq!(stats.minibatches, 40);
        let policy = reed_common::policy::Policy::from_safetensors(&ppo.policy_weights()).unwrap();
        let mut mean1 = [0.0f32];
        policy.draw(&[0.5], None, &mut mean1).unwrap();
        assert!(mean1[0] > mean0[0] + 0.05, "mean {} → {}", mean0[0], mean1[0]);
        assert!(stats.clip_fraction > 0.0 && stats.approx_kl > 0.0, "{stats:?}");
    }

    use rand::SeedableRng;
}
