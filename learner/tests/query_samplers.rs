//! Query samplers: the uncertainty scores on hand-computed probabilities, and whole-episode
//! segments from the replay buffer.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reed_learner::query::{QuerySpec, SamplerKind, kcenter_greedy, sample_segments, select_pairs, top_m, uncertainty};
use reed_learner::replay::{ReplayBuffer, Transition};
use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};
use tch::{Device, Tensor};

#[test]
fn disagreement_is_the_std_and_entropy_the_mean_entropy_across_members() {
    // 3 members × 3 pairs of P[σ1 ≻ σ0].
    let probs = Tensor::from_slice(&[0.5f64, 0.9, 0.1, 0.5, 0.1, 0.2, 0.5, 0.5, 0.3]).view([3, 3]);
    let d = uncertainty(SamplerKind::Disagreement, &probs);
    assert!(d[0].abs() < 1e-12, "all members agree on pair 0");
    let want = |xs: [f64; 3]| {
        let m = xs.iter().sum::<f64>() / 3.0;
        (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 3.0).sqrt()
    };
    assert!((d[1] - want([0.9, 0.1, 0.5])).abs() < 1e-12);
    assert!((d[2] - want([0.1, 0.2, 0.3])).abs() < 1e-12);
    assert_eq!(top_m(&d, 2), [1, 2]);

    let e = uncertainty(SamplerKind::Entropy, &probs);
    let h = |p: f64| -(p * p.ln()) - (1.0 - p) * (1.0 - p).ln();
    assert!((e[0] - std::f64::consts::LN_2).abs() < 1e-12, "maximal at 0.5");
    assert!((e[1] - (h(0.9) + h(0.1) + h(0.5)) / 3.0).abs() < 1e-12);
    assert_eq!(top_m(&e, 1), [0]);
}

fn buffer(episodes: usize, len: usize) -> ReplayBuffer {
    let mut buf = ReplayBuffer::new(episodes * len + 7, 2, 1, 1);
    for e in 0..episodes {
        for t in 0..len {
            let o = [e as f32, t as f32];
            buf.push(&Transition {
                obs: &o,
                action: &[0.5],
                next_obs: &o,
                true_reward: t as f32,
                terminal: false,
                episode_end: t + 1 == len,
                qpos: &[0.0],
                predicted_reward: None,
            })
            .unwrap();
        }
    }
    // An unfinished episode is never sampled.
    for t in 0..7 {
        buf.push(&Transition {
            obs: &[99.0, t as f32],
            action: &[0.5],
            next_obs: &[0.0; 2],
            true_reward: 0.0,
            terminal: false,
            episode_end: false,
            qpos: &[0.0],
            predicted_reward: None,
        })
        .unwrap();
    }
    buf
}

#[test]
fn segments_are_consecutive_steps_of_recent_whole_episodes() {
    let buf = buffer(12, 30);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let segs = sample_segments(&buf, &mut rng, 500, 10, 5).unwrap();
    for s in &segs {
        assert!(s.episode >= 7, "only the last 5 episodes: got {}", s.episode);
        let ep = s.obs[0];
        assert!(ep < 99.0);
        for k in 0..10 {
            assert_eq!(s.obs[2 * k], ep);
            assert_eq!(s.obs[2 * k + 1], (s.start + k) as f32);
        }
        assert!(s.start < 30 - 10, "start in [0, len_episode - len)");
    }
    let starts: std::collections::BTreeSet<usize> = segs.iter().map(|s| s.start).collect();
    assert_eq!(starts.len(), 20, "every start in [0, 20) occurs");
    assert!(sample_segments(&buf, &mut rng, 1, 30, 5).is_err(), "no episode is longer than 30");
}

#[test]
fn samplers_return_m_pairs() {
    let buf = buffer(6, 30);
    let ens =
        RewardEnsemble::new(RewardConfig { hidden: 8, ..RewardConfig::pebble(2, 1, RewardArch::Base) }, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for kind in [
        SamplerKind::Uniform,
        SamplerKind::Disagreement,
        SamplerKind::Entropy,
        SamplerKind::KCenter,
        SamplerKind::KCenterDisagreement,
        SamplerKind::KCenterEntropy,
    ] {
        let q = QuerySpec { sampler: kind, pairs: 4, segment_len: 10, episodes: 100, large_batch: 10 };
        let pairs = select_pairs(&q, &ens, &buf, &[], &mut rng).unwrap();
        assert_eq!(pairs.len(), 4, "{kind:?}");
        assert!(pairs.iter().all(|(a, b)| a.true_rewards.len() == 10 && b.true_rewards.len() == 10));
    }
}

#[test]
fn kcenter_picks_the_farthest_point_each_time() {
    // Labelled: the origin. Candidates on a line and one just off it.
    let existing = Tensor::from_slice(&[0.0f32, 0.0]).view([1, 2]);
    let cands = Tensor::from_slice(&[1.0f32, 0.0, 5.0, 0.0, 2.0, 0.0, 5.0, 1.0]).view([4, 2]);
    // (5,1) is farthest from the origin; then (2,0) is farthest from {origin, (5,1)}
    // (its distance 2 beats (1,0)'s 1 and (5,0)'s 1); then (1,0) and (5,0) tie at 1: lower index.
    assert_eq!(kcenter_greedy(&cands, &existing, 2), [3, 2]);
    assert_eq!(kcenter_greedy(&cands, &existing, 4), [3, 2, 0, 1]);
    // With nothing labelled the first pick is the first candidate (all at infinity).
    let none = Tensor::zeros([0, 2], (tch::Kind::Float, Device::Cpu));
    assert_eq!(kcenter_greedy(&cands, &none, 2), [0, 3]);
}
