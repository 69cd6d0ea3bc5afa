//! REED's SPR losses: known values on tiny batches, gradients against finite differences,
//! training that lowers the loss, and the copy of the shared layers into the reward net.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reed_learner::reed::{Reed, ReedConfig, SprObjective, SprOptimizer, negative_cosine, nt_xent};
use reed_learner::replay::{ReplayBuffer, Transition};
use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};
use tch::{Device, Kind, Tensor};

mod common;
use common::check_gradients;

fn t(v: &[f64], rows: i64) -> Tensor {
    Tensor::from_slice(v).view([rows, -1])
}

#[test]
fn negative_cosine_known_values() {
    let y_hat = t(&[1.0, 0.0, 0.0, 2.0, 3.0, 3.0], 3);
    let y = t(&[2.0, 0.0, 1.0, 0.0, -1.0, -1.0], 3);
    // cos = 1, 0, −1 → mean 0 → loss 0; and identical vectors give −1.
    assert!(negative_cosine(&y_hat, &y).double_value(&[]).abs() < 1e-12);
    assert!((negative_cosine(&y, &y).double_value(&[]) + 1.0).abs() < 1e-12);
}

#[test]
fn nt_xent_known_values() {
    // One pair: each vector's only candidate is its partner → loss 0.
    assert!(nt_xent(&t(&[1.0, 2.0], 1), &t(&[-3.0, 0.5], 1), 0.5).double_value(&[]).abs() < 1e-12);
    // Two orthogonal pairs, τ = 1: every row sees its partner at cos 1 and two others at 0:
    // −log(e / (e + 2)) = log(1 + 2/e).
    let y_hat = t(&[1.0, 0.0, 0.0, 1.0], 2);
    let y = t(&[3.0, 0.0, 0.0, 0.5], 2);
    let want = (1.0 + 2.0 / std::f64::consts::E).ln();
    let got = nt_xent(&y_hat, &y, 1.0).double_value(&[]);
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    // τ = 0.5 sharpens: log(1 + 2/e²).
    let want = (1.0 + 2.0 / std::f64::consts::E.powi(2)).ln();
    assert!((nt_xent(&y_hat, &y, 0.5).double_value(&[]) - want).abs() < 1e-12);
}

fn reward_cfg() -> RewardConfig {
    RewardConfig { hidden: 16, ..RewardConfig::pebble(4, 2, RewardArch::Saf { state_embed: 6, action_embed: 3 }) }
}

fn reed(objective: SprObjective) -> Reed {
    let cfg = ReedConfig {
        objective,
        optimizer: SprOptimizer::Adam,
        lr: 1e-3,
        epochs: 3,
        batch_size: 32,
        comparison_dim: 4,
        max_steps_per_update: None,
        k_step: 1,
    };
    Reed::new(cfg, &reward_cfg(), Device::Cpu)
}

#[test]
fn spr_loss_gradients_match_finite_differences() {
    tch::set_num_threads(1);
    for objective in [SprObjective::SimSiam, SprObjective::Contrastive { temperature: 0.5 }] {
        tch::manual_seed(0);
        let mut r = reed(objective);
        r.vs.double();
        let d = (Kind::Double, Device::Cpu);
        let (s, a, s2) = (Tensor::randn([7, 4], d), Tensor::randn([7, 2], d), Tensor::randn([7, 4], d));
        let params: Vec<Tensor> =
            r.vs.variables().into_iter().filter(|(n, _)| n.starts_with("member0.")).map(|(_, t)| t).collect();
        let net = &r.nets[0];
        // The target is a stop-gradient constant: hold it fixed while θ moves.
        let y = net.target(&s2);
        check_gradients(&format!("{objective:?}"), &params, &|| r.objective(&net.predict(&s, &a), &y));
    }
}

/// A buffer whose next state follows from state and action: s′ = 0.9·s + [a, a] · 0.1.
fn dynamics_buffer(n: usize) -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut buf = ReplayBuffer::new(n, 4, 2, 1);
    let mut s = [0.0f32; 4];
    for t in 0..n {
        let a: [f32; 2] = [rand::Rng::random_range(&mut rng, -1.0..1.0), rand::Rng::random_range(&mut rng, -1.0..1.0)];
        let s2 = [0.9 * s[0] + 0.1 * a[0], 0.9 * s[1] + 0.1 * a[1], 0.9 * s[2] + 0.1 * a[0], 0.9 * s[3] + 0.1 * a[1]];
        buf.push(&Transition {
            obs: &s,
            action: &a,
            next_obs: &s2,
            true_reward: 0.0,
            terminal: false,
            episode_end: t % 100 == 99,
            qpos: &[0.0],
            predicted_reward: None,
        })
        .unwrap();
        s = if t % 100 == 99 { [0.0; 4] } else { s2 };
    }
    buf
}

#[test]
fn training_lowers_the_loss_and_the_shared_layers_reach_the_reward_net() {
    tch::set_num_threads(1);
    tch::manual_seed(1);
    let buf = dynamics_buffer(2000);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for objective in [SprObjective::SimSiam, SprObjective::Contrastive { temperature: 0.5 }] {
        let mut r = reed(objective);
        let stats = r.train(&buf, &mut rng);
        assert_eq!(stats.steps, 3 * 2000usize.div_ceil(32));
        assert!(stats.last_loss < stats.first_loss, "{objective:?}: {stats:?}");
    }
    // k = 10 (sweep-into): pairs only within episodes, 91 of each 100-step episode.
    let mut r = reed(SprObjective::Contrastive { temperature: 0.1 });
    r.cfg.k_step = 10;
    let stats = r.train(&buf, &mut rng);
    assert_eq!(stats.steps, 3 * (20 * 91usize).div_ceil(32));
    assert!(stats.last_loss < stats.first_loss, "k = 10: {stats:?}");
    let mut r = reed(SprObjective::SimSiam);
    r.cfg.max_steps_per_update = Some(5);
    assert_eq!(r.train(&buf, &mut rng).steps, 5, "the budget caps the steps");

    let mut ens = RewardEnsemble::new(reward_cfg(), Device::Cpu);
    let head_before = ens.vs.variables()["member1.head.weight"].copy();
    // 3 members × (state, action encoders + 3 trunk layers) × (weight, bias).
    assert_eq!(r.copy_into(&mut ens), 3 * 5 * 2);
    let (src, dst) = (r.vs.variables(), ens.vs.variables());
    for name in ["member0.state_encoder.weight", "member2.trunk.2.bias", "member1.action_encoder.weight"] {
        assert_eq!((&src[name] - &dst[name]).abs().max().double_value(&[]), 0.0, "{name}");
    }
    assert_eq!(
        (&dst["member1.head.weight"] - head_before).abs().max().double_value(&[]),
        0.0,
        "the reward head is the reward net's own"
    );
}
