//! Timings of the learner's neural-network workloads on tch, for `bench/nn.sh` and
//! `bench/sac_update.sh` (which time the same workloads in PyTorch in the same run).

use std::time::Instant;

use reed_common::config::Precision;
use reed_learner::sac::{Batch, Sac, SacConfig};
use tch::{Device, Kind, Tensor};

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of `f` over `iters` runs after `warmup` runs.
pub fn time(warmup: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    median(
        (0..iters)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

pub fn random_batch(n: i64, obs: i64, act: i64) -> Batch {
    let d = (Kind::Float, Device::Cpu);
    Batch {
        obs: Tensor::randn([n, obs], d),
        action: Tensor::rand([n, act], d) * 2.0 - 1.0,
        reward: Tensor::rand([n, 1], d),
        next_obs: Tensor::randn([n, obs], d),
        not_done: Tensor::ones([n, 1], d),
    }
}

/// One full SAC update (critic, actor, temperature, target) at the given shapes, in seconds:
/// through libtorch (`Sac::update_libtorch`) and as a run trains (`Sac::update`: `sac::cpu` on
/// the CPU in f32, libtorch otherwise), its twin critics on two threads with `apart`
/// (`Sac::run_critics_apart`).
pub fn sac_update(
    obs: i64,
    act: i64,
    hidden: i64,
    batch: i64,
    precision: Precision,
    apart: bool,
    iters: usize,
) -> (f64, f64) {
    let cfg = SacConfig { hidden_dim: hidden, precision, ..SacConfig::dmc(obs, act, 5e-4) };
    tch::manual_seed(0);
    let mut sac = Sac::new(cfg.clone(), Device::Cpu);
    let b = random_batch(batch, obs, act);
    let mut step = 0u64;
    let libtorch = time(3, iters, || {
        step += 1;
        sac.update_libtorch(&b, step);
    });
    tch::manual_seed(0);
    let mut sac = Sac::new(cfg, Device::Cpu);
    sac.run_critics_apart(apart);
    let ours = time(3, iters, || {
        step += 1;
        sac.update(&b, step);
    });
    (libtorch, ours)
}

use reed_learner::nets::{LinearInit, Mlp};
use tch::nn::{Module, OptimizerConfig, VarStore};

/// fwd + bwd + Adam of `members` MLPs (`inp → hidden^depth → 1`, PyTorch-default init) on
/// `rows` random rows with an MSE loss: the critic step (1 member) and the reward-ensemble step
/// (3 members, one Adam over all).
pub fn train_step(
    members: usize,
    inp: i64,
    hidden: i64,
    depth: usize,
    rows: i64,
    precision: Precision,
    iters: usize,
) -> f64 {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let nets: Vec<Mlp> = (0..members)
        .map(|m| Mlp::new(&(vs.root() / m.to_string()), inp, hidden, 1, depth, LinearInit::TorchDefault, precision))
        .collect();
    let mut opt = tch::nn::Adam::default().build(&vs, 3e-4).unwrap();
    let x = Tensor::randn([rows, inp], (Kind::Float, Device::Cpu));
    let y = Tensor::randn([rows, 1], (Kind::Float, Device::Cpu));
    time(3, iters, || {
        let loss = nets
            .iter()
            .map(|n| n.forward(&x).mse_loss(&y, tch::Reduction::Mean))
            .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b);
        opt.zero_grad();
        loss.backward();
        opt.step();
    })
}

/// Single-row deterministic action of a 24 → 1024 → 1024 → 2·12 actor: tch and pure Rust.
pub fn policy_forward(iters: usize) -> (f64, f64) {
    tch::manual_seed(0);
    let sac = Sac::new(SacConfig::dmc(24, 12, 1e-4), Device::Cpu);
    let obs: Vec<f32> = (0..24).map(|i| (i as f32 * 0.37).sin()).collect();
    let tch_s = time(20, iters, || {
        std::hint::black_box(sac.act(&obs, false));
    });
    let policy = reed_common::policy::Policy::from_safetensors(&sac.actor_weights()).unwrap();
    let mut out = vec![0.0; 12];
    let rust_s = time(20, iters, || {
        policy.act(&obs, None, &mut out).unwrap();
        std::hint::black_box(&out);
    });
    (tch_s, rust_s)
}

/// 16 random (s, a, s′) batches for `members` SPR members, every member on its own rows, as
/// REED trains: `[members, batch, ·]` each.
pub fn spr_batches(members: i64, batch: i64, obs: i64, act: i64) -> Vec<(Tensor, Tensor, Tensor)> {
    let d = (Kind::Float, Device::Cpu);
    (0..16)
        .map(|_| {
            (
                Tensor::randn([members, batch, obs], d),
                Tensor::rand([members, batch, act], d) * 2.0 - 1.0,
                Tensor::randn([members, batch, obs], d),
            )
        })
        .collect()
}

/// The same batches as flat rows, what `CpuSpr::step` reads.
pub fn flat_batches(data: &[(Tensor, Tensor, Tensor)]) -> Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let flat = |t: &Tensor| Vec::<f32>::try_from(t.contiguous().view([-1])).expect("f32");
    data.iter().map(|(s, a, s2)| (flat(s), flat(a), flat(s2))).collect()
}

/// `pairs` random labelled segment pairs of `segment` steps, the labels alternating.
pub fn preferences(obs: i64, act: i64, pairs: usize, segment: usize) -> Vec<reed_learner::reward::Preference> {
    use reed_common::Label;
    let seg =
        |dim: i64| Vec::<f32>::try_from(Tensor::randn([segment as i64 * dim], (Kind::Float, Device::Cpu))).unwrap();
    (0..pairs)
        .map(|i| reed_learner::reward::Preference {
            obs: [seg(obs), seg(obs)],
            act: [seg(act), seg(act)],
            label: if i % 2 == 0 { Label::PreferFirst } else { Label::PreferSecond },
        })
        .collect()
}

/// Median seconds of one REED SPR step (3 members, losses summed, one optimiser step) on a
/// random batch of (s, a, s′).
/// Seconds per SPR step: through libtorch (`Reed::step`, what a GPU runs) and through the
/// libtorch-free CPU step (`CpuSpr`, what REED trains with on the CPU), on the same batches.
pub fn reed_step(
    obs: i64,
    act: i64,
    embed: (i64, i64),
    batch: i64,
    cfg: reed_learner::reed::ReedConfig,
    iters: usize,
) -> (f64, f64) {
    use reed_learner::reward::{RewardArch, RewardConfig};
    tch::manual_seed(0);
    let rcfg = RewardConfig::pebble(obs, act, RewardArch::Saf { state_embed: embed.0, action_embed: embed.1 });
    let reed = reed_learner::reed::Reed::new(cfg, &rcfg, Device::Cpu);
    let mut opt = reed.optimizer();
    let data = spr_batches(rcfg.members as i64, batch, obs, act);
    let mut i = 0;
    let tch_s = time(20, iters, || {
        let (s, a, s2) = &data[i % 16];
        i += 1;
        reed.step(&mut opt, s, a, s2);
    });
    let rows = flat_batches(&data);
    let mut cpu = reed_learner::reed::cpu::CpuSpr::load(&reed);
    let cpu_s = time(20, iters, || {
        let (s, a, s2) = &rows[i % 16];
        i += 1;
        cpu.step(s, a, s2, batch as usize);
    });
    (tch_s, cpu_s)
}

/// Seconds of one epoch of `RewardEnsemble::train_epoch` (median of `epochs`) through
/// libtorch's ops and through reed's CPU step (`reward_cpu`), on `pairs` random pairs.
pub fn reward_epoch(
    obs: i64,
    act: i64,
    arch: reed_learner::reward::RewardArch,
    pairs: usize,
    segment: usize,
    batch: usize,
    epochs: usize,
) -> (f64, f64) {
    use rand::SeedableRng;
    use reed_common::config::Engine;
    use reed_learner::reward::{RewardConfig, RewardEnsemble};
    tch::manual_seed(0);
    let data = preferences(obs, act, pairs, segment);
    let run = |engine| {
        tch::manual_seed(0);
        let cfg = RewardConfig { batch_size: batch, engine, ..RewardConfig::pebble(obs, act, arch) };
        let mut ens = RewardEnsemble::new(cfg, Device::Cpu);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        time(2, epochs, || {
            ens.train_epoch(&data, &mut rng);
        })
    };
    (run(Engine::Libtorch), run(Engine::Auto))
}

/// Seconds of one k-NN state entropy (median of `iters`): libtorch's `cdist` then `topk`
/// (`pebble::state_entropy` with `Engine::Libtorch`), and reed's (`Engine::Auto`).
pub fn state_entropy(batch: i64, n: i64, obs: i64, k: usize, iters: usize) -> (f64, f64) {
    tch::manual_seed(0);
    let all = Tensor::randn([n, obs], (Kind::Float, Device::Cpu));
    let batches: Vec<Tensor> =
        (0..8).map(|_| all.index_select(0, &Tensor::randint(n, [batch], (Kind::Int64, Device::Cpu)))).collect();
    let mut i = 0;
    let mut check = Vec::new();
    let topk_s = time(5, iters, || {
        let b = &batches[i % 8];
        i += 1;
        check.push(reed_learner::pebble::state_entropy(b, &all, k, reed_common::config::Engine::Libtorch).view([-1]));
    });
    let mut ours = Vec::new();
    i = 0;
    let ours_s = time(5, iters, || {
        let b = &batches[i % 8];
        i += 1;
        ours.push(reed_learner::pebble::state_entropy(b, &all, k, reed_common::config::Engine::Auto).view([-1]));
    });
    // The same values, call for call.
    for (a, b) in check.iter().zip(&ours) {
        assert!(a.equal(b), "state_entropy differs from cdist + topk");
    }
    (topk_s, ours_s)
}

/// Median seconds of the two forward passes a SAC run makes on every env step, through
/// libtorch's ops as before and through what a run takes now: the sampled action
/// (`actor.sample(..).action`, with the log-probability, before; `Sac::act` now) and the
/// reward ensemble's r̂ of one row (`predict_libtorch`; `predict`, reed's forward on the
/// CPU), for PEBBLE's base net and REED's SAF net. Asserts each pair gives the same bits.
pub fn per_step(obs: i64, act: i64, hidden: i64, iters: usize) -> [(f64, f64); 3] {
    use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};
    tch::manual_seed(0);
    let sac = Sac::new(SacConfig { hidden_dim: hidden, ..SacConfig::dmc(obs, act, 1e-3) }, Device::Cpu);
    let o: Vec<f32> = Vec::try_from(Tensor::randn([obs], (Kind::Float, Device::Cpu))).expect("f32");
    let a: Vec<f32> = Vec::try_from(Tensor::rand([act], (Kind::Float, Device::Cpu)) * 2.0 - 1.0).expect("f32");
    let before = || {
        tch::no_grad(|| {
            let t = Tensor::from_slice(&o).view([1, obs]);
            Vec::<f32>::try_from(sac.actor.sample(&t).action.view([-1])).expect("f32")
        })
    };
    tch::manual_seed(1);
    let want = before();
    tch::manual_seed(1);
    assert_eq!(sac.act(&o, true), want, "Sac::act draws actor.sample's action");
    let act_s = (time(20, iters, || drop(before())), time(20, iters, || drop(sac.act(&o, true))));
    let saf = RewardArch::Saf { state_embed: 20, action_embed: 4 };
    let r = [RewardArch::Base, saf].map(|arch| {
        let ens = RewardEnsemble::new(RewardConfig::pebble(obs, act, arch), Device::Cpu);
        assert_eq!(ens.predict(&o, &a), ens.predict_libtorch(&o, &a), "reed's r̂ is libtorch's");
        (time(20, iters, || drop(ens.predict_libtorch(&o, &a))), time(20, iters, || drop(ens.predict(&o, &a))))
    });
    [act_s, r[0], r[1]]
}
