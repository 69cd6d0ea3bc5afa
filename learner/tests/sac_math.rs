//! SAC's losses against finite differences, and the update's bookkeeping (soft target update,
//! critic reset, weight export), on small shapes in double precision.

use reed_learner::nets::{Actor, load_safetensors, soft_update, to_safetensors};
use reed_learner::sac::{Batch, Sac, SacConfig};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

mod common;
use common::check_gradients;

fn small_sac() -> Sac {
    tch::manual_seed(0);
    let mut cfg = SacConfig::dmc(5, 3, 1e-3);
    cfg.hidden_dim = 16;
    let mut sac = Sac::new(cfg, Device::Cpu);
    for vs in [&mut sac.actor_vs, &mut sac.critic_vs, &mut sac.target_vs, &mut sac.alpha_vs] {
        vs.double();
    }
    sac
}

fn batch(n: i64, obs: i64, act: i64) -> Batch {
    let d = (Kind::Double, Device::Cpu);
    Batch {
        obs: Tensor::randn([n, obs], d),
        action: Tensor::rand([n, act], d) * 2.0 - 1.0,
        reward: Tensor::rand([n, 1], d),
        next_obs: Tensor::randn([n, obs], d),
        not_done: Tensor::from_slice(&[1.0f64, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0]).view([n, 1]),
    }
}

#[test]
fn critic_loss_gradients_match_finite_differences() {
    let sac = small_sac();
    let b = batch(8, 5, 3);
    let noise = Tensor::randn([8, 3], (Kind::Double, Device::Cpu));
    let params: Vec<Tensor> = sac.critic_vs.trainable_variables();
    check_gradients("critic loss", &params, &|| sac.critic_loss(&b, &noise));
}

#[test]
fn actor_loss_gradients_through_a_frozen_critic_match_finite_differences() {
    let sac = small_sac();
    let b = batch(8, 5, 3);
    let noise = Tensor::randn([8, 3], (Kind::Double, Device::Cpu));
    let params: Vec<Tensor> = sac.actor_vs.trainable_variables();
    check_gradients("actor loss", &params, &|| sac.actor_and_alpha_loss(&b.obs, &noise).0);
}

#[test]
fn temperature_loss_gradient_is_alpha_times_mean_entropy_gap() {
    let sac = small_sac();
    let b = batch(8, 5, 3);
    let noise = Tensor::randn([8, 3], (Kind::Double, Device::Cpu));
    let params = vec![sac.log_alpha.shallow_clone()];
    check_gradients("temperature loss", &params, &|| sac.actor_and_alpha_loss(&b.obs, &noise).1);
    // d/d log α of mean(α·(−log π − H̄)) = α·mean(−log π − H̄), H̄ = −|A| = −3.
    let (_, _, log_prob) = sac.actor_and_alpha_loss(&b.obs, &noise);
    let want = sac.alpha().double_value(&[]) * (-log_prob + 3.0).mean(None).double_value(&[]);
    let got = sac.log_alpha.grad().double_value(&[]);
    assert!((got - want).abs() < 1e-9, "{got} vs {want}");
}

#[test]
fn log_prob_is_the_squashed_gaussian_density() {
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let actor = Actor::new(&vs.root(), 4, 2, 8, 2, (-5.0, 2.0));
    let obs = Tensor::randn([6, 4], (Kind::Float, Device::Cpu));
    let noise = Tensor::randn([6, 2], (Kind::Float, Device::Cpu));
    let s = actor.sample_with_noise(&obs, &noise);
    let (mu, log_std) = actor.gaussian(&obs);
    let x = &mu + log_std.exp() * &noise;
    // log N(x; μ, σ) − Σ log(1 − tanh(x)²), written the naive way.
    let normal = -((&x - &mu) / log_std.exp()).square() / 2.0 - &log_std - (2.0 * std::f64::consts::PI).sqrt().ln();
    let jac = (x.tanh().square() * -1.0 + 1.0).log();
    let want = (normal - jac).sum_dim_intlist(-1, true, None);
    let err = (s.log_prob - want).abs().max().double_value(&[]);
    assert!(err < 1e-4, "max error {err}");
    // log-std stays inside its bounds.
    assert!(log_std.min().double_value(&[]) >= -5.0 && log_std.max().double_value(&[]) <= 2.0);
}

#[test]
fn soft_update_moves_the_target_by_tau() {
    tch::manual_seed(2);
    let src = VarStore::new(Device::Cpu);
    let _a = Actor::new(&src.root(), 3, 2, 8, 2, (-5.0, 2.0));
    let mut dst = VarStore::new(Device::Cpu);
    let _b = Actor::new(&dst.root(), 3, 2, 8, 2, (-5.0, 2.0));
    let before: Vec<(String, Tensor)> = dst.variables().into_iter().map(|(n, t)| (n, t.copy())).collect();
    soft_update(&src, &mut dst, 0.25);
    let s = src.variables();
    let d = dst.variables();
    for (name, old) in before {
        let want = &s[&name] * 0.25 + old * 0.75;
        let err = (&d[&name] - want).abs().max().double_value(&[]);
        assert!(err < 1e-7, "{name}: {err}");
    }
}

#[test]
fn target_updates_on_even_steps_only_and_reset_renews_the_critic_alone() {
    let mut sac = Sac::new(SacConfig { hidden_dim: 16, batch_size: 8, ..SacConfig::dmc(5, 3, 1e-3) }, Device::Cpu);
    let d = (Kind::Float, Device::Cpu);
    let b = Batch {
        obs: Tensor::randn([8, 5], d),
        action: Tensor::rand([8, 3], d),
        reward: Tensor::rand([8, 1], d),
        next_obs: Tensor::randn([8, 5], d),
        not_done: Tensor::ones([8, 1], d),
    };
    let snapshot = |vs: &VarStore| -> Vec<u8> { to_safetensors(vs).unwrap() };
    let t0 = snapshot(&sac.target_vs);
    sac.update(&b, 1);
    assert_eq!(snapshot(&sac.target_vs), t0, "odd step: target untouched");
    sac.update(&b, 2);
    assert_ne!(snapshot(&sac.target_vs), t0, "even step: target moved");
    assert_ne!(snapshot(&sac.target_vs), snapshot(&sac.critic_vs), "moved by τ, not copied");

    let (actor, alpha, critic) = (snapshot(&sac.actor_vs), snapshot(&sac.alpha_vs), snapshot(&sac.critic_vs));
    sac.reset_critic();
    assert_eq!(snapshot(&sac.actor_vs), actor);
    assert_eq!(snapshot(&sac.alpha_vs), alpha);
    assert_ne!(snapshot(&sac.critic_vs), critic);
    assert_eq!(snapshot(&sac.target_vs), snapshot(&sac.critic_vs), "a fresh target starts as the fresh critic");
    let stats = sac.update(&b, 3);
    assert!(stats.critic_loss.is_finite());
    // B-Pref's `update_after_reset` counts its own updates: 50 of 100 soft-update the target,
    // whichever env step the first round falls on (before, every one at an even step did).
    let (last, target_updates) = sac.update_after_reset(100, || Batch {
        obs: b.obs.shallow_clone(),
        action: b.action.shallow_clone(),
        reward: b.reward.shallow_clone(),
        next_obs: b.next_obs.shallow_clone(),
        not_done: b.not_done.shallow_clone(),
    });
    assert_eq!(target_updates, 50);
    assert!(last.actor_loss.is_some(), "the actor updates too");
}

#[test]
fn actor_weights_round_trip_through_safetensors() {
    tch::manual_seed(3);
    let sac = Sac::new(SacConfig { hidden_dim: 16, ..SacConfig::dmc(5, 3, 1e-3) }, Device::Cpu);
    let bytes = sac.actor_weights();
    let mut vs = VarStore::new(Device::Cpu);
    let actor = Actor::new(&vs.root(), 5, 3, 16, 2, (-5.0, 2.0));
    load_safetensors(&mut vs, &bytes).unwrap();
    let obs = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
    let diff = (actor.mean_action(&obs) - sac.actor.mean_action(&obs)).abs().max().double_value(&[]);
    assert_eq!(diff, 0.0);
    let names: Vec<String> =
        safetensors::SafeTensors::deserialize(&bytes).unwrap().names().into_iter().map(String::from).collect();
    assert!(names.contains(&"trunk.0.weight".to_string()) && names.contains(&"trunk.4.bias".to_string()), "{names:?}");
    let wrong = Sac::new(SacConfig { hidden_dim: 8, ..SacConfig::dmc(5, 3, 1e-3) }, Device::Cpu).actor_weights();
    assert!(load_safetensors(&mut vs, &wrong).unwrap_err().to_string().contains("want F32"));
}

#[test]
fn presets_carry_table_4() {
    let d = SacConfig::dmc(24, 6, 5e-4);
    assert_eq!((d.hidden_dim, d.hidden_depth, d.batch_size, d.actor_lr, d.critic_lr), (1024, 2, 512, 5e-4, 5e-4));
    assert_eq!((d.discount, d.tau, d.critic_target_update_frequency, d.init_temperature), (0.99, 5e-3, 2, 0.1));
    assert_eq!((d.betas, d.log_std_bounds), ((0.9, 0.999), (-5.0, 2.0)));
    let m = SacConfig::metaworld(39, 4);
    assert_eq!((m.hidden_dim, m.hidden_depth, m.batch_size, m.actor_lr), (256, 3, 1024, 3e-4));
}
