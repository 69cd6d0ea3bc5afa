//! SAC's CPU update (`sac::cpu`) against the libtorch update it replaces: the same losses,
//! temperature and entropy, and after several updates (actor every step, target every
//! second) the same critic, target, actor, temperature and Adam moments, for the DMC
//! networks (2 hidden layers) and Meta-World's (3).

use reed_common::config::Engine;
use reed_learner::sac::{Batch, Sac, SacConfig};
use tch::{Device, Kind, Tensor};

/// libtorch's generator is one per process: the tests take turns with it.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn sac(depth: usize, seed: i64) -> Sac {
    tch::manual_seed(seed);
    let cfg = SacConfig { hidden_dim: 32, hidden_depth: depth, batch_size: 16, ..SacConfig::dmc(5, 3, 3e-3) };
    Sac::new(cfg, Device::Cpu)
}

fn batch(seed: i64) -> Batch {
    tch::manual_seed(seed);
    let opts = (Kind::Float, Device::Cpu);
    Batch {
        obs: Tensor::randn([16, 5], opts),
        action: Tensor::rand([16, 3], opts) * 2.0 - 1.0,
        reward: Tensor::randn([16, 1], opts),
        next_obs: Tensor::randn([16, 5], opts),
        not_done: Tensor::rand([16, 1], opts).gt(0.2).to_kind(Kind::Float),
    }
}

/// Every tensor the update changes, by name.
fn state(s: &Sac) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    for (prefix, vs) in
        [("actor", &s.actor_vs), ("critic", &s.critic_vs), ("target", &s.target_vs), ("alpha", &s.alpha_vs)]
    {
        out.extend(vs.variables().into_iter().map(|(n, t)| (format!("{prefix}.{n}"), t)));
    }
    for (prefix, opt) in [("actor_opt", &s.actor_opt), ("critic_opt", &s.critic_opt), ("alpha_opt", &s.alpha_opt)] {
        out.extend(opt.state().into_iter().map(|(n, t)| (format!("{prefix}.{n}"), t)));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn assert_same_state(a: &Sac, b: &Sac, after: &str) {
    for ((name, x), (_, y)) in state(a).iter().zip(state(b)) {
        let (x, y) = (x.to_kind(Kind::Double), y.to_kind(Kind::Double));
        let scale = y.abs().max().double_value(&[]).max(1e-3);
        let worst = (&x - &y).abs().max().double_value(&[]);
        // Sums in another order: a few float ulps of each gradient, which Adam's m/√v maps to
        // steps that differ by about as little.
        assert!(worst <= 1e-4 * scale, "{after}: `{name}` differs by {worst:e} (largest magnitude {scale:e})");
    }
}

fn check(depth: usize) {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (mut ours, mut theirs) = (sac(depth, 11), sac(depth, 11));
    assert_same_state(&ours, &theirs, "construction");
    for step in 0..6u64 {
        let b = batch(100 + step as i64);
        tch::manual_seed(7 + step as i64);
        let o = ours.update(&b, step);
        tch::manual_seed(7 + step as i64);
        let t = theirs.update_libtorch(&b, step);
        let close = |what: &str, x: f64, y: f64| {
            assert!((x - y).abs() <= 1e-4 * y.abs().max(1.0), "step {step}: {what} {x} vs libtorch {y}");
        };
        close("critic loss", o.critic_loss, t.critic_loss);
        close("actor loss", o.actor_loss.unwrap(), t.actor_loss.unwrap());
        close("alpha loss", o.alpha_loss.unwrap(), t.alpha_loss.unwrap());
        close("entropy", o.entropy.unwrap(), t.entropy.unwrap());
        close("alpha", o.alpha, t.alpha);
        assert_eq!(o.target_updated, t.target_updated);
        assert_same_state(&ours, &theirs, &format!("update at step {step}"));
    }
    // The updates moved the weights (a comparison of two untouched nets would pass too).
    let fresh = sac(depth, 11);
    let moved = state(&ours)
        .iter()
        .zip(state(&fresh))
        .filter(|((n, x), (_, y))| n.starts_with("critic.") && (x - y).abs().max().double_value(&[]) > 1e-3)
        .count();
    assert!(moved >= 2 * (depth + 1), "only {moved} critic tensors moved");
}

#[test]
fn the_cpu_update_is_libtorchs_for_dmc_networks() {
    check(2);
}

#[test]
fn the_cpu_update_is_libtorchs_for_metaworld_networks() {
    check(3);
}

#[test]
fn a_critic_reset_rebinds_the_cpu_update_to_the_new_critic() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (mut ours, mut theirs) = (sac(2, 3), sac(2, 3));
    for step in 0..2u64 {
        let b = batch(step as i64);
        tch::manual_seed(step as i64);
        ours.update(&b, step);
        tch::manual_seed(step as i64);
        theirs.update_libtorch(&b, step);
    }
    tch::manual_seed(9);
    ours.reset_critic();
    tch::manual_seed(9);
    theirs.reset_critic();
    for step in 0..3u64 {
        let b = batch(50 + step as i64);
        tch::manual_seed(step as i64);
        ours.update(&b, step);
        tch::manual_seed(step as i64);
        theirs.update_libtorch(&b, step);
        assert_same_state(&ours, &theirs, &format!("update {step} after the reset"));
    }
}

#[test]
fn the_libtorch_engine_updates_through_libtorch_bit_for_bit() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let with = |engine| {
        tch::manual_seed(5);
        let cfg = SacConfig { hidden_dim: 32, batch_size: 16, engine, ..SacConfig::dmc(5, 3, 3e-3) };
        Sac::new(cfg, Device::Cpu)
    };
    let (mut a, mut b, mut c) = (with(Engine::Libtorch), with(Engine::Libtorch), with(Engine::Auto));
    let mut auto_differs = false;
    for step in 0..3u64 {
        let x = batch(step as i64);
        tch::manual_seed(step as i64);
        a.update(&x, step);
        tch::manual_seed(step as i64);
        b.update_libtorch(&x, step);
        tch::manual_seed(step as i64);
        c.update(&x, step);
    }
    for (((name, x), (_, y)), (_, z)) in state(&a).iter().zip(state(&b)).zip(state(&c)) {
        assert!(x.equal(&y), "`{name}`: the libtorch engine is not the libtorch update");
        auto_differs |= !x.equal(&z);
    }
    assert!(auto_differs, "the auto engine ran the libtorch update too");
}

#[test]
fn bf16_products_stay_near_the_f32_update() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let with = |precision| {
        tch::manual_seed(8);
        let cfg = SacConfig { hidden_dim: 64, batch_size: 16, precision, ..SacConfig::dmc(5, 3, 3e-3) };
        Sac::new(cfg, Device::Cpu)
    };
    use reed_common::config::Precision;
    let (mut f32_, mut bf16) = (with(Precision::F32), with(Precision::Bf16Matmul));
    for step in 0..3u64 {
        let x = batch(20 + step as i64);
        tch::manual_seed(step as i64);
        let a = f32_.update(&x, step);
        tch::manual_seed(step as i64);
        let b = bf16.update(&x, step);
        // bfloat16 keeps 8 bits of mantissa: products within ~1 % of f32's.
        for (what, x, y) in [
            ("critic loss", a.critic_loss, b.critic_loss),
            ("actor loss", a.actor_loss.unwrap(), b.actor_loss.unwrap()),
        ] {
            assert!((x - y).abs() <= 0.03 * x.abs().max(0.1), "step {step}: {what} f32 {x} vs bf16 {y}");
            if step == 0 {
                assert_ne!(x, y, "{what}: the bf16 update computed in f32");
            }
        }
    }
}

/// The twin critics on two threads (`Sac::run_critics_apart`, what `device.threads ≥ 2` runs)
/// are the one-thread update to the bit: at the quick preset's shapes, where MKL would split a
/// product between two threads, against the serial update on one.
#[test]
fn the_critics_on_two_threads_are_the_one_thread_update_bit_for_bit() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (obs, act, rows) = (17, 6, 256);
    let make = |apart: bool| {
        tch::manual_seed(21);
        let mut s =
            Sac::new(SacConfig { hidden_dim: 256, batch_size: rows, ..SacConfig::dmc(obs, act, 1e-3) }, Device::Cpu);
        s.run_critics_apart(apart);
        s
    };
    let run = |sac: &mut Sac, threads: i32| {
        tch::set_num_threads(threads);
        let mut stats = Vec::new();
        for step in 0..5u64 {
            tch::manual_seed(300 + step as i64);
            let opts = (Kind::Float, Device::Cpu);
            let b = Batch {
                obs: Tensor::randn([rows as i64, obs], opts),
                action: Tensor::rand([rows as i64, act], opts) * 2.0 - 1.0,
                reward: Tensor::randn([rows as i64, 1], opts),
                next_obs: Tensor::randn([rows as i64, obs], opts),
                not_done: Tensor::ones([rows as i64, 1], opts),
            };
            let u = sac.update(&b, step);
            stats.push((u.critic_loss, u.actor_loss, u.alpha_loss, u.entropy, u.alpha, u.target_updated));
        }
        stats
    };
    let (mut one, mut two) = (make(false), make(true));
    let threads_before = tch::get_num_threads();
    let (serial, apart) = (run(&mut one, 1), run(&mut two, 2));
    tch::set_num_threads(threads_before);
    assert_eq!(serial, apart, "the losses, temperature, entropy and target steps");
    for ((name, x), (_, y)) in state(&one).iter().zip(state(&two)) {
        assert!(x.equal(&y), "`{name}` differs between the serial update and the critics apart");
    }
    // Five updates moved the critic (two untouched nets would be equal too).
    let fresh = make(false);
    assert!(
        state(&one).iter().zip(state(&fresh)).any(|((n, x), (_, y))| n.starts_with("critic.") && !x.equal(&y)),
        "the critic did not move"
    );
}
