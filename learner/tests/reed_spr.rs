//! REED's SPR losses: known values on tiny batches, gradients against finite differences,
//! training that lowers the loss, the copy of the shared layers into the reward net, and what
//! ml-reed's trainer does each round: per-member shuffles, an 80/20 split, a fresh optimiser,
//! and its heads.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reed_common::config::SprHeads;
use reed_learner::reed::{
    Reed, ReedConfig, SprObjective, SprOptimizer, TRAIN_SPLIT, negative_cosine, nt_xent, projection_spread,
};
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

fn reed_with(objective: SprObjective, heads: SprHeads, comparison_dim: i64) -> Reed {
    let cfg = ReedConfig {
        objective,
        optimizer: SprOptimizer::Adam,
        lr: 1e-3,
        epochs: 3,
        batch_size: 32,
        comparison_dim,
        heads,
        max_steps_per_update: None,
        k_step: 1,
        engine: reed_common::config::Engine::Auto,
        ahead: false,
    };
    Reed::new(cfg, &reward_cfg(), Device::Cpu)
}

fn reed(objective: SprObjective) -> Reed {
    reed_with(objective, SprHeads::Paper, 4)
}

const OBJECTIVES: [SprObjective; 2] = [SprObjective::SimSiam, SprObjective::Contrastive { temperature: 0.5 }];

#[test]
fn batched_losses_are_each_members_loss_summed() {
    let d = (Kind::Double, Device::Cpu);
    let (y_hat, y) = (Tensor::randn([3, 5, 4], d), Tensor::randn([3, 5, 4], d));
    for (name, f) in [
        ("cosine", &(|a: &Tensor, b: &Tensor| negative_cosine(a, b)) as &dyn Fn(&Tensor, &Tensor) -> Tensor),
        ("nt-xent", &|a: &Tensor, b: &Tensor| nt_xent(a, b, 0.5)),
    ] {
        let whole = f(&y_hat, &y).double_value(&[]);
        let each: f64 = (0..3).map(|m| f(&y_hat.get(m), &y.get(m)).double_value(&[])).sum();
        assert!((whole - each).abs() < 1e-12, "{name}: {whole} vs {each}");
    }
}

#[test]
fn spr_loss_gradients_match_finite_differences() {
    tch::set_num_threads(1);
    for heads in [SprHeads::Paper, SprHeads::Official] {
        for objective in OBJECTIVES {
            tch::manual_seed(0);
            let mut r = reed_with(objective, heads, 24);
            r.vs.double();
            let d = (Kind::Double, Device::Cpu);
            let (s, a, s2) = (Tensor::randn([3, 7, 4], d), Tensor::randn([3, 7, 2], d), Tensor::randn([3, 7, 4], d));
            let params: Vec<Tensor> = r.vs.trainable_variables();
            // The target is a stop-gradient constant: hold it fixed while θ moves.
            let y = r.nets.target(&s2);
            check_gradients(&format!("{heads:?} {objective:?}"), &params, &|| r.objective(&r.nets.predict(&s, &a), &y));
        }
    }
}

#[test]
fn the_heads_are_the_papers_or_ml_reeds() {
    let shapes = |r: &Reed| {
        let mut v: Vec<(String, Vec<i64>)> = r.vs.variables().into_iter().map(|(n, t)| (n, t.size())).collect();
        v.sort();
        v.into_iter()
            .filter(|(n, _)| n.starts_with("next_state_projector") || n.starts_with("consistency"))
            .collect::<Vec<_>>()
    };
    let s = |n: &str, v: &[i64]| (n.to_string(), v.to_vec());
    // The paper: a linear bottleneck of 4 comparison units and a linear head on it.
    assert_eq!(
        shapes(&reed_with(SprObjective::SimSiam, SprHeads::Paper, 4)),
        [
            s("consistency_predictor.bias", &[3, 1, 4]),
            s("consistency_predictor.weight", &[3, 4, 4]),
            s("next_state_projector.bias", &[3, 1, 4]),
            s("next_state_projector.weight", &[3, 4, 6]),
        ]
    );
    // ml-reed's SimSiam: Linear(256, 32, no bias) → BatchNorm(32) → ReLU → Linear(32, 256).
    assert_eq!(
        shapes(&reed_with(SprObjective::SimSiam, SprHeads::Official, 256)),
        [
            s("consistency_predictor.0.weight", &[3, 32, 256]),
            s("consistency_predictor.1.bias", &[3, 1, 32]),
            s("consistency_predictor.1.weight", &[3, 1, 32]),
            s("consistency_predictor.3.bias", &[3, 1, 256]),
            s("consistency_predictor.3.weight", &[3, 256, 32]),
            s("next_state_projector.bias", &[3, 1, 256]),
            s("next_state_projector.weight", &[3, 256, 6]),
        ]
    );
    // ml-reed's contrastive variant has no prediction head.
    assert_eq!(
        shapes(&reed_with(SprObjective::Contrastive { temperature: 0.5 }, SprHeads::Official, 256)),
        [s("next_state_projector.bias", &[3, 1, 256]), s("next_state_projector.weight", &[3, 256, 6])]
    );
}

#[test]
fn projection_spread_is_zero_when_collapsed_and_about_one_when_spread() {
    let d = (Kind::Float, Device::Cpu);
    tch::manual_seed(2);
    assert!(projection_spread(&Tensor::ones([3, 500, 64], d)) < 1e-6);
    let spread = projection_spread(&Tensor::randn([3, 500, 64], d));
    assert!((spread - 1.0).abs() < 0.05, "{spread}");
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
    let train = |n: usize| ((n as f64) * TRAIN_SPLIT) as usize;
    for heads in [SprHeads::Paper, SprHeads::Official] {
        for objective in OBJECTIVES {
            let mut r = reed_with(objective, heads, if heads == SprHeads::Paper { 4 } else { 64 });
            let stats = r.train(&buf, &mut rng);
            // 80 % of the transitions train, the rest is evaluated.
            assert_eq!(stats.steps, 3 * train(2000).div_ceil(32));
            assert!(stats.last_loss < stats.first_loss, "{heads:?} {objective:?}: {stats:?}");
            assert!(stats.valid_loss.is_finite() && stats.projection_spread > 0.0, "{stats:?}");
        }
    }
    // k = 10 (sweep-into): pairs only within episodes, 91 of each 100-step episode.
    let mut r = reed(SprObjective::Contrastive { temperature: 0.1 });
    r.cfg.k_step = 10;
    let stats = r.train(&buf, &mut rng);
    assert_eq!(stats.steps, 3 * train(20 * 91).div_ceil(32));
    assert!(stats.last_loss < stats.first_loss, "k = 10: {stats:?}");
    let mut r = reed(SprObjective::SimSiam);
    r.cfg.max_steps_per_update = Some(5);
    assert_eq!(r.train(&buf, &mut rng).steps, 5, "the budget caps the steps");

    let mut ens = RewardEnsemble::new(reward_cfg(), Device::Cpu);
    let head_before = ens.vs.variables()["member1.head.weight"].copy();
    // 3 members × (state, action encoders + 3 trunk layers) × (weight, bias).
    assert_eq!(r.copy_into(&mut ens), 3 * 5 * 2);
    let (src, dst) = (r.vs.variables(), ens.vs.variables());
    for (stacked, m, member) in [
        ("state_encoder.weight", 0, "member0.state_encoder.weight"),
        ("trunk.2.bias", 2, "member2.trunk.2.bias"),
        ("action_encoder.weight", 1, "member1.action_encoder.weight"),
    ] {
        let s = src[stacked].get(m).reshape(dst[member].size());
        assert_eq!((&s - &dst[member]).abs().max().double_value(&[]), 0.0, "{member}");
    }
    assert_eq!(
        (&dst["member1.head.weight"] - head_before).abs().max().double_value(&[]),
        0.0,
        "the reward head is the reward net's own"
    );
    // And back: the reward members' shared layers into the SPR nets.
    tch::no_grad(|| {
        let _ = dst["member2.trunk.1.weight"].shallow_clone().fill_(0.25);
    });
    assert_eq!(r.copy_from(&ens), 3 * 5 * 2);
    assert_eq!(r.vs.variables()["trunk.1.weight"].get(2).mean(None).double_value(&[]), 0.25);
}

/// Copies member 0's SPR weights into every member.
fn make_members_identical(r: &Reed) {
    tch::no_grad(|| {
        for (_, t) in r.vs.variables() {
            let first = t.get(0).copy();
            for m in 1..t.size()[0] {
                t.get(m).copy_(&first);
            }
        }
    });
}

fn members_differ(r: &Reed) -> f64 {
    r.vs.variables().values().map(|t| (t.get(1) - t.get(0)).abs().max().double_value(&[])).fold(0.0, f64::max)
}

#[test]
fn every_member_steps_on_its_own_shuffle() {
    // Members that start alike stay alike if they see the same minibatches (their gradients
    // are the same); ml-reed gives each its own loader, so they part.
    tch::set_num_threads(1);
    tch::manual_seed(3);
    let buf = dynamics_buffer(600);
    let mut r = reed(SprObjective::SimSiam);
    r.cfg.epochs = 1;
    make_members_identical(&r);
    assert_eq!(members_differ(&r), 0.0);
    r.train(&buf, &mut ChaCha8Rng::seed_from_u64(4));
    assert!(members_differ(&r) > 1e-4, "the members trained on the same batches");
}

#[test]
fn every_round_starts_a_fresh_optimiser() {
    // A round run after another must equal the same round run by a new Reed from the same
    // weights: no Adam moments carry over (ml-reed builds a new trainer per update).
    tch::set_num_threads(1);
    tch::manual_seed(5);
    let buf = dynamics_buffer(600);
    let mut a = reed(SprObjective::Contrastive { temperature: 0.5 });
    a.cfg.epochs = 1;
    a.train(&buf, &mut ChaCha8Rng::seed_from_u64(6));
    let mut b = reed(SprObjective::Contrastive { temperature: 0.5 });
    b.cfg.epochs = 1;
    b.vs.copy(&a.vs).unwrap();
    let sa = a.train(&buf, &mut ChaCha8Rng::seed_from_u64(7));
    let sb = b.train(&buf, &mut ChaCha8Rng::seed_from_u64(7));
    assert_eq!(sa, sb);
    for (name, t) in a.vs.variables() {
        assert_eq!((&t - &b.vs.variables()[&name]).abs().max().double_value(&[]), 0.0, "{name}");
    }
}
