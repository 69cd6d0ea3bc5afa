//! Actors' pure-Rust policy (`reed_common::policy`) equals the tch actor it was exported from.

use reed_common::policy::Policy;
use reed_learner::sac::{Sac, SacConfig};
use tch::{Device, Kind, Tensor};

#[test]
fn pure_rust_policy_equals_tch_forward() {
    for (obs_dim, act_dim, hidden) in [(24, 6, 64), (78, 12, 1024)] {
        tch::manual_seed(4);
        let sac = Sac::new(SacConfig { hidden_dim: hidden, ..SacConfig::dmc(obs_dim, act_dim, 1e-3) }, Device::Cpu);
        let policy = Policy::from_safetensors(&sac.actor_weights(), (-5.0, 2.0)).unwrap();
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
    assert!(Policy::from_safetensors(b"not safetensors", (-5.0, 2.0)).is_err());
    let sac = Sac::new(SacConfig { hidden_dim: 8, ..SacConfig::dmc(4, 2, 1e-3) }, Device::Cpu);
    let p = Policy::from_safetensors(&sac.actor_weights(), (-5.0, 2.0)).unwrap();
    let mut out = vec![0.0; 2];
    assert!(p.act(&[0.0; 5], None, &mut out).is_err(), "5 values are not whole observations of 4");
    assert!(p.act(&[0.0; 4], Some(&[0.0; 3]), &mut out).is_err());
}
