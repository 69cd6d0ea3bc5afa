//! The reward ensemble: Bradley–Terry gradients against finite differences, and learning a
//! known reward from oracle labels.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::Label;
use reed_learner::reward::{PairBatch, Preference, RewardArch, RewardConfig, RewardEnsemble, bradley_terry_loss};
use tch::{Device, Kind, Tensor};

mod common;
use common::check_gradients;

const OBS: i64 = 4;
const ACT: i64 = 2;
const LEN: usize = 10;

fn small(arch: RewardArch) -> RewardConfig {
    // Tests run side by side: one libtorch thread each avoids oversubscribing CI's 2 cores.
    tch::set_num_threads(1);
    RewardConfig { hidden: 64, lr: 1e-3, max_epochs: 100, ..RewardConfig::pebble(OBS, ACT, arch) }
}

const SAF: RewardArch = RewardArch::Saf { state_embed: 16, action_embed: 8 };

#[test]
fn bradley_terry_gradients_match_finite_differences() {
    for arch in [RewardArch::Base, SAF] {
        tch::manual_seed(0);
        let mut ens = RewardEnsemble::new(small(arch), Device::Cpu);
        ens.vs.double();
        let d = (Kind::Double, Device::Cpu);
        let b = PairBatch {
            obs: Tensor::randn([6, 2, 5, OBS], d),
            act: Tensor::rand([6, 2, 5, ACT], d) * 2.0 - 1.0,
            target: Tensor::from_slice(&[0.0f64, 1.0, 0.5, 1.0, 0.0, 0.5]),
        };
        let net = &ens.members[1];
        let params: Vec<Tensor> =
            ens.vs.variables().into_iter().filter(|(n, _)| n.starts_with("member1.")).map(|(_, t)| t).collect();
        assert_eq!(params.len(), if arch == RewardArch::Base { 8 } else { 12 });
        check_gradients(&format!("{arch:?} Bradley–Terry"), &params, &|| bradley_terry_loss(net, &b).0);
    }
}

#[test]
fn the_loss_is_the_cross_entropy_of_the_segment_returns() {
    tch::manual_seed(1);
    let ens = RewardEnsemble::new(small(RewardArch::Base), Device::Cpu);
    let d = (Kind::Float, Device::Cpu);
    let b = PairBatch {
        obs: Tensor::randn([4, 2, 3, OBS], d),
        act: Tensor::rand([4, 2, 3, ACT], d),
        target: Tensor::from_slice(&[0.0f32, 1.0, 0.5, 1.0]),
    };
    let net = &ens.members[0];
    let (loss, right) = bradley_terry_loss(net, &b);
    // By hand: R_k = Σ_t r̂; p1 = e^{R1} / (e^{R0} + e^{R1}).
    let r = net.forward(&b.obs, &b.act).squeeze_dim(-1).sum_dim_intlist(-1, false, None);
    let (r0, r1): (Vec<f32>, Vec<f32>) =
        (Vec::try_from(r.select(1, 0)).unwrap(), Vec::try_from(r.select(1, 1)).unwrap());
    let y = [0.0f32, 1.0, 0.5, 1.0];
    let mut want = 0.0f64;
    let mut want_right = 0;
    for i in 0..4 {
        let p1 = 1.0 / (1.0 + ((r0[i] - r1[i]) as f64).exp());
        want -= (1.0 - y[i] as f64) * (1.0 - p1).ln() + y[i] as f64 * p1.ln();
        if y[i] != 0.5 && ((r1[i] > r0[i]) == (y[i] > 0.5)) {
            want_right += 1;
        }
    }
    want /= 4.0;
    assert!((loss.double_value(&[]) - want).abs() < 1e-6, "{} vs {want}", loss.double_value(&[]));
    assert_eq!(right, want_right);
}

/// The hidden reward the oracle sees: a smooth function of state and action.
fn true_reward(s: &[f32], a: &[f32]) -> f32 {
    s[0] - 0.5 * s[1] * s[1] + 0.3 * a[0] * s[2] - 0.2 * a[1]
}

fn random_pair(rng: &mut ChaCha8Rng) -> Preference {
    let mut obs = [vec![], vec![]];
    let mut act = [vec![], vec![]];
    let mut ret = [0.0f32; 2];
    for k in 0..2 {
        for _ in 0..LEN {
            let s: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
            ret[k] += true_reward(&s, &a);
            obs[k].extend(s);
            act[k].extend(a);
        }
    }
    let label = if ret[1] > ret[0] { Label::PreferSecond } else { Label::PreferFirst };
    Preference { obs, act, label }
}

#[test]
fn oracle_labels_of_a_known_reward_are_learned_to_ninety_percent_held_out() {
    for arch in [RewardArch::Base, SAF] {
        tch::manual_seed(2);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let train: Vec<Preference> = (0..2000).map(|_| random_pair(&mut rng)).collect();
        let held_out: Vec<Preference> = (0..500).map(|_| random_pair(&mut rng)).collect();
        let mut ens = RewardEnsemble::new(small(arch), Device::Cpu);
        let stats = ens.train(&train, &mut rng);
        // Predict every held-out step at once, then sum per segment.
        let obs: Vec<f32> = held_out.iter().flat_map(|p| p.obs.concat()).collect();
        let act: Vec<f32> = held_out.iter().flat_map(|p| p.act.concat()).collect();
        let r = ens.predict(&obs, &act);
        let mut right = 0;
        for (i, p) in held_out.iter().enumerate() {
            let ret = |k: usize| -> f32 { r[(2 * i + k) * LEN..(2 * i + k + 1) * LEN].iter().sum() };
            right += usize::from((ret(1) > ret(0)) == (p.label == Label::PreferSecond));
        }
        let acc = right as f64 / held_out.len() as f64;
        eprintln!(
            "{arch:?}: train accuracy {:.3} after {} epochs, held-out accuracy {acc:.3}",
            stats.accuracy, stats.epochs
        );
        assert!(acc >= 0.90, "{arch:?}: held-out accuracy {acc}");
    }
}

#[test]
fn prediction_is_the_ensemble_mean_and_equal_labels_train() {
    tch::manual_seed(3);
    let mut ens = RewardEnsemble::new(small(RewardArch::Base), Device::Cpu);
    let obs: Vec<f32> = (0..3 * OBS as usize).map(|i| (i as f32 * 0.3).sin()).collect();
    let act: Vec<f32> = (0..3 * ACT as usize).map(|i| (i as f32 * 0.7).cos()).collect();
    let mean = ens.predict(&obs, &act);
    let o = Tensor::from_slice(&obs).view([3, OBS]);
    let a = Tensor::from_slice(&act).view([3, ACT]);
    for row in 0..3 {
        let each: Vec<f64> = ens.members.iter().map(|m| m.forward(&o, &a).double_value(&[row, 0])).collect();
        let want = each.iter().sum::<f64>() / each.len() as f64;
        assert!((mean[row as usize] as f64 - want).abs() < 1e-6);
    }
    // A dataset of Equal labels alone trains (toward equal returns) and reports no strict pairs right.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let data: Vec<Preference> = (0..8).map(|_| Preference { label: Label::Equal, ..random_pair(&mut rng) }).collect();
    let s = ens.train(&data, &mut rng);
    assert!(s.loss.is_finite() && s.epochs >= 1);
}
