//! Actors' pure-Rust policy (`reed_common::policy`) equals the tch actor it was exported from:
//! SAC's tanh-Gaussian and PPO's clipped Gaussian with its observation normalisation.

use rand::{Rng, SeedableRng};
use reed_common::policy::Policy;
use reed_learner::ppo::{Ppo, PpoConfig, Rollout, StreamSteps};
use reed_learner::sac::{Sac, SacConfig};
use tch::{Device, Kind, Tensor};

/// libtorch's generator is one per process: the tests take turns with it.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn pure_rust_policy_equals_tch_forward() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The third clamps far tighter than B-Pref's (−5, 2): the weights' header carries it.
    for (obs_dim, act_dim, hidden, log_std_bounds) in
        [(24, 6, 64, (-5.0, 2.0)), (78, 12, 1024, (-5.0, 2.0)), (24, 6, 64, (-0.5, 0.1))]
    {
        tch::manual_seed(4);
        let cfg = SacConfig { hidden_dim: hidden, log_std_bounds, ..SacConfig::dmc(obs_dim, act_dim, 1e-3) };
        let sac = Sac::new(cfg, Device::Cpu);
        let policy = Policy::from_safetensors(&sac.actor_weights()).unwrap();
        assert_eq!((policy.obs_dim(), policy.act_dim()), (obs_dim as usize, act_dim as usize));
        let n = 8;
        let obs = Tensor::randn([n, obs_dim], (Kind::Float, Device::Cpu)) * 3.0;
        let noise = Tensor::randn([n, act_dim], (Kind::Float, Device::Cpu));
        let obs_v: Vec<f32> = Vec::try_from(obs.view([-1])).unwrap();
        let noise_v: Vec<f32> = Vec::try_from(noise.view([-1])).unwrap();

        let want_mean: Vec<f32> = Vec::try_from(sac.actor.mean_action(&obs).view([-1])).unwrap();
        let want_sample: Vec<f32> =
            Vec::try_from(tch::no_grad(|| sac.actor.sample_with_noise(&obs, &noise).action).view([-1])).unwrap();
        let mut got = vec![0.0; (n * act_dim) as usize];
        policy.act(&obs_v, None, &mut got).unwrap();
        let err = got.iter().zip(&want_mean).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(err <= 1e-5, "deterministic, hidden {hidden}: {err:e}");
        policy.act(&obs_v, Some(&noise_v), &mut got).unwrap();
        let err = got.iter().zip(&want_sample).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(err <= 1e-5, "stochastic, hidden {hidden}: {err:e}");
    }
}

#[test]
fn malformed_weights_are_refused() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    assert!(Policy::from_safetensors(b"not safetensors").is_err());
    let sac = Sac::new(SacConfig { hidden_dim: 8, ..SacConfig::dmc(4, 2, 1e-3) }, Device::Cpu);
    for bad in ["nan,1", "2,-5", "-5", "-5,inf", "a,b"] {
        let meta = [(reed_common::policy::LOG_STD_BOUNDS_KEY.to_string(), bad.to_string())].into();
        let vars = sac.actor_vs.variables().into_iter().collect();
        let bytes = reed_learner::nets::tensors_to_safetensors(vars, Some(meta)).unwrap();
        let err = Policy::from_safetensors(&bytes).map(|_| ()).expect_err(bad);
        assert!(err.to_string().contains("log_std_bounds"), "{bad}: {err}");
    }
    let p = Policy::from_safetensors(&sac.actor_weights()).unwrap();
    let mut out = vec![0.0; 2];
    assert!(p.act(&[0.0; 5], None, &mut out).is_err(), "5 values are not whole observations of 4");
    assert!(p.act(&[0.0; 4], Some(&[0.0; 3]), &mut out).is_err());
}

#[test]
fn pure_rust_ppo_policy_equals_tch_forward_with_the_same_normalisation() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(5);
    let (od, ad) = (17usize, 6usize);
    let cfg = PpoConfig {
        obs_dim: od as i64,
        act_dim: ad as i64,
        lr: 1e-3,
        batch_size: 64,
        n_envs: 1,
        rollout: 256,
        epochs: 2,
        unsup_epochs: 2,
        clip: 0.2,
        gae_lambda: 0.92,
        discount: 0.99,
        ent_coef: 0.0,
        vf_coef: 0.5,
        max_grad_norm: 0.5,
        hidden_dim: 256,
        hidden_depth: 3,
        normalize_obs: true,
    };
    let mut ppo = Ppo::new(cfg, Device::Cpu);
    // One update on observations far from N(0, 1): the statistics and the weights move.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut s = StreamSteps::default();
    for _ in 0..256 {
        let o: Vec<f32> = (0..od).map(|j| 5.0 + j as f32 + rng.random_range(-3.0..3.0)).collect();
        s.obs.extend_from_slice(&o);
        s.next_obs.extend_from_slice(&o);
        let a: Vec<f32> = (0..ad).map(|_| rng.random_range(-1.5..1.5)).collect();
        s.action.extend(a.iter().map(|x| x.clamp(-1.0, 1.0)));
        s.sample.extend_from_slice(&a);
        s.true_reward.push(rng.random_range(0.0..1.0));
        s.terminal.push(false);
        s.episode_end.push(false);
    }
    let mut r = Rollout::default();
    r.streams.insert(0, s);
    let flat = r.flatten();
    ppo.update(&flat, &flat.steps.true_reward.clone(), 2, &mut rng);
    assert!(ppo.obs_norm.mean[0] > 4.0, "the statistics took the rollout in");

    let policy = Policy::from_safetensors(&ppo.policy_weights()).unwrap();
    assert!(policy.is_ppo());
    assert_eq!((policy.obs_dim(), policy.act_dim()), (od, ad));
    let obs = &flat.steps.obs[..8 * od];
    let want = ppo.mean_action(obs);
    let mut got = vec![0.0; 8 * ad];
    policy.draw(obs, None, &mut got).unwrap();
    let err = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(err <= 1e-5, "mean: {err:e}");
    // A draw is μ + σ·ε with the learner's σ, and the env gets it clipped.
    let noise: Vec<f32> = (0..8 * ad).map(|_| rng.random_range(-2.0..2.0)).collect();
    policy.draw(obs, Some(&noise), &mut got).unwrap();
    let log_std = ppo.log_std();
    for (k, g) in got.iter().enumerate() {
        let w = want[k] + log_std[k % ad].exp() * noise[k];
        assert!((g - w).abs() <= 1e-5, "draw {k}: {g} vs {w}");
    }
    let mut acted = vec![0.0; 8 * ad];
    policy.act(obs, Some(&noise), &mut acted).unwrap();
    assert!(acted.iter().zip(&got).all(|(a, d)| *a == d.clamp(-1.0, 1.0)));
}

/// The acting path's draw (`Actor::sample_action`, what `Sac::act` takes) is `Actor::sample`'s
/// action to the bit from the same generator state, and leaves the generator where `sample`
/// does: a run that acts through it is the same run.
#[test]
fn the_acting_draw_is_samples_action_to_the_bit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for (obs_dim, act_dim, hidden, n) in [(17, 6, 256, 1), (24, 6, 64, 1), (78, 12, 256, 1), (24, 6, 64, 5)] {
        tch::manual_seed(7);
        let sac = Sac::new(SacConfig { hidden_dim: hidden, ..SacConfig::dmc(obs_dim, act_dim, 1e-3) }, Device::Cpu);
        let obs = Tensor::randn([n, obs_dim], (Kind::Float, Device::Cpu)) * 3.0;
        for seed in 0..50 {
            tch::manual_seed(seed);
            let want: Vec<f32> = Vec::try_from(tch::no_grad(|| sac.actor.sample(&obs).action).view([-1])).unwrap();
            let next_want = Tensor::randn([1], (Kind::Float, Device::Cpu)).double_value(&[0]);
            tch::manual_seed(seed);
            let got: Vec<f32> = Vec::try_from(tch::no_grad(|| sac.actor.sample_action(&obs)).view([-1])).unwrap();
            let next_got = Tensor::randn([1], (Kind::Float, Device::Cpu)).double_value(&[0]);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "{obs_dim}/{act_dim}, seed {seed}");
            assert_eq!(next_got.to_bits(), next_want.to_bits(), "the generator moved on alike");
        }
    }
}

/// `Sac::act` on reed's CPU path (`sac::cpu::ActingPolicy`) is libtorch's draw and mean action
/// to the bit, leaves the generator where libtorch's leaves it, and acts with the weights
/// the actor holds after in-place writes (an optimiser's, a checkpoint's `copy_`) made after
/// its binding.
#[test]
fn the_cpu_acting_draw_is_libtorchs_to_the_bit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // The quick preset's cheetah, the paper's walker and quadruped, Meta-World's 3 × 256.
    let shapes = [(17, 6, 256, 2), (24, 6, 1024, 2), (78, 12, 1024, 2), (39, 4, 256, 3)];
    for (obs_dim, act_dim, hidden, depth) in shapes {
        tch::manual_seed(11);
        let cfg = SacConfig { hidden_dim: hidden, hidden_depth: depth, ..SacConfig::dmc(obs_dim, act_dim, 1e-3) };
        let sac = Sac::new(cfg, Device::Cpu);
        let mut rng = rand::rngs::StdRng::seed_from_u64(obs_dim as u64);
        let compare = |sac: &Sac, rng: &mut rand::rngs::StdRng, what: &str| {
            for seed in 0..40 {
                // Observations of every scale an env gives, a few far out.
                let scale = [0.1, 1.0, 3.0, 30.0][seed as usize % 4];
                let obs: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0f32..1.0) * scale).collect();
                tch::manual_seed(seed);
                let want = sac.act_libtorch(&obs, true);
                let next_want = Tensor::randn([1], (Kind::Float, Device::Cpu)).double_value(&[0]);
                tch::manual_seed(seed);
                let got = sac.act(&obs, true);
                let next_got = Tensor::randn([1], (Kind::Float, Device::Cpu)).double_value(&[0]);
                assert_eq!(bits(&got), bits(&want), "{obs_dim}→{hidden}×{depth}→{act_dim} {what}, seed {seed}: sample");
                assert_eq!(next_got.to_bits(), next_want.to_bits(), "the generator moved on alike");
                let (got, want) = (sac.act(&obs, false), sac.act_libtorch(&obs, false));
                assert_eq!(bits(&got), bits(&want), "{obs_dim}→{hidden}×{depth}→{act_dim} {what}, seed {seed}: mean");
            }
        };
        compare(&sac, &mut rng, "at initialisation");
        // Moved in place after the binding: log-stds spread over the whole of (−5, 2), means
        // past tanh's linear range.
        tch::no_grad(|| {
            for (_, mut t) in sac.actor_vs.variables() {
                let moved = &t + t.randn_like() * 0.3;
                t.copy_(&moved);
            }
        });
        compare(&sac, &mut rng, "after in-place writes");
    }
}
