//! The reward ensemble's CPU step (`reward_cpu`) against the libtorch step it replaces, for
//! both architectures: the same loss, the same count of pairs ranked right and every gradient
//! on one minibatch (each member on its own pairs, in chunks and a partial last one); then
//! the same epochs of `train_epoch` (several minibatches, each an Adam step), the same weights
//! and Adam moments after them, and the same early stop of a whole round.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reed_common::Label;
use reed_common::config::Engine;
use reed_learner::reward::cpu::{BoundEnsemble, CpuReward};
use reed_learner::reward::{Preference, RewardArch, RewardConfig, RewardEnsemble, bradley_terry_loss};
use tch::{Device, Kind, Tensor};

const OBS: i64 = 5;
const ACT: i64 = 3;
/// 30-step segments: 8 pairs make a chunk of `reward_cpu`, so a minibatch of 20 is three.
const LEN: usize = 30;

fn ensemble(arch: RewardArch, engine: Engine) -> RewardEnsemble {
    tch::set_num_threads(1);
    tch::manual_seed(5);
    let cfg = RewardConfig {
        hidden: 32,
        lr: 3e-3,
        batch_size: 20,
        max_epochs: 40,
        engine,
        ..RewardConfig::pebble(OBS, ACT, arch)
    };
    RewardEnsemble::new(cfg, Device::Cpu)
}

/// `n` pairs of random segments with every kind of label (Skip is dropped before training).
fn dataset(n: usize, seed: i64) -> Vec<Preference> {
    tch::manual_seed(seed);
    let seg = |dim: i64, scale: f64| {
        Vec::<f32>::try_from((Tensor::randn([LEN as i64 * dim], (Kind::Float, Device::Cpu)) * scale).view([-1]))
            .unwrap()
    };
    (0..n)
        .map(|i| Preference {
            obs: [seg(OBS, 1.0), seg(OBS, 1.0)],
            act: [seg(ACT, 0.5), seg(ACT, 0.5)],
            label: [Label::PreferFirst, Label::PreferSecond, Label::Equal, Label::PreferSecond][i % 4],
        })
        .collect()
}

/// libtorch's generator is one per process: the tests take turns with it.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

const SAF: RewardArch = RewardArch::Saf { state_embed: 6, action_embed: 4 };

fn close(what: &str, ours: f64, theirs: f64) {
    assert!((ours - theirs).abs() <= 1e-5 * theirs.abs().max(1.0), "{what}: {ours} vs libtorch {theirs}");
}

/// Every parameter and Adam moment of the two ensembles agree, to 1e-4 of the largest value of
/// its kind (parameter, first or second moment) anywhere in the ensemble: a gradient that is a
/// sum with cancellation is exact only to a few ulps of the terms it sums, which can be much of
/// its own size, and Adam's steps (lr · m̂/√v̂) pass that on at the learning rate's scale
/// whatever the parameter's own size.
fn assert_same_state(a: &RewardEnsemble, b: &RewardEnsemble, after: &str) {
    let state = |e: &RewardEnsemble| {
        let mut s: Vec<(String, Tensor)> = e.vs.variables().into_iter().collect();
        s.extend(e.opt.state());
        s.sort_by(|x, y| x.0.cmp(&y.0));
        s.into_iter().map(|(n, t)| (n, t.to_kind(Kind::Double))).collect::<Vec<_>>()
    };
    let (sa, sb) = (state(a), state(b));
    assert_eq!(sa.len(), sb.len());
    let largest = |prefix: &str| {
        sb.iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|(_, t)| t.abs().max().double_value(&[]))
            .fold(0.0, f64::max)
    };
    let (m_scale, v_scale, p_scale) = (largest("m."), largest("v."), largest("member"));
    for ((name, x), (_, y)) in sa.iter().zip(&sb) {
        let scale = match name.split('.').next() {
            Some("m") => m_scale,
            Some("v") => v_scale,
            _ => p_scale,
        };
        let worst = (x - y).abs().max().double_value(&[]);
        assert!(worst <= 1e-4 * scale, "{after}: `{name}` differs by {worst:e} (scale {scale:e})");
    }
}

/// The members' summed loss on `order` and every parameter's gradient, by libtorch.
fn libtorch_minibatch(ens: &RewardEnsemble, data: &[Preference], order: &[Vec<usize>], kind: Kind) -> (f64, Vec<i64>) {
    let mut losses = Vec::new();
    let mut right = Vec::new();
    for (m, net) in ens.members.iter().enumerate() {
        let mut b = ens.batch(data, &order[m]);
        (b.obs, b.act, b.target) = (b.obs.to_kind(kind), b.act.to_kind(kind), b.target.to_kind(kind));
        let (l, r) = bradley_terry_loss(net, &b);
        losses.push(l);
        right.push(r);
    }
    let loss = Tensor::stack(&losses, 0).sum(None);
    loss.backward();
    (loss.double_value(&[]), right)
}

#[test]
fn one_minibatch_has_libtorchs_loss_ranking_and_gradients() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for arch in [RewardArch::Base, SAF] {
        let ens = ensemble(arch, Engine::Libtorch);
        let mut exact = ensemble(arch, Engine::Libtorch);
        exact.vs.double();
        let data = dataset(40, 1);
        // Each member its own pairs (20, a multiple of no chunk size), as an epoch's shuffles.
        let order: [Vec<usize>; 3] =
            [(0..20).collect(), (20..40).rev().collect(), (0..40).step_by(2).collect::<Vec<_>>()];
        let (loss, right) = libtorch_minibatch(&ens, &data, &order, Kind::Float);
        let (exact_loss, _) = libtorch_minibatch(&exact, &data, &order, Kind::Double);
        let mut cpu = CpuReward::bind(&ens);
        let st = cpu.minibatch(&data, &[&order[0], &order[1], &order[2]]);
        close(&format!("{arch:?} loss"), st.loss, loss);
        close(&format!("{arch:?} loss (f64)"), st.loss, exact_loss);
        assert_eq!(st.right, right, "{arch:?}: pairs ranked right, per member");
        let vars = ens.vs.variables();
        let exact_vars = exact.vs.variables();
        assert_eq!(vars.len(), 3 * if arch == RewardArch::Base { 8 } else { 12 });
        for (name, t) in vars {
            let f64s = |t: &Tensor| Vec::<f64>::try_from(t.grad().to_kind(Kind::Double).view([-1])).unwrap();
            let (theirs, want) = (f64s(&t), f64s(&exact_vars[&name]));
            let got = cpu.grad(&name);
            let err = |g: &mut dyn Iterator<Item = f64>| g.zip(&want).fold(0f64, |s, (g, w)| s.max((g - w).abs()));
            let (ours_err, theirs_err) = (err(&mut got.iter().map(|&v| v as f64)), err(&mut theirs.into_iter()));
            let scale = want.iter().fold(0f64, |s, v| s.max(v.abs()));
            assert!(scale > 1e-6, "{arch:?} `{name}`: the gradient is all zero, nothing was compared");
            // As exact as f32 gets: within 1e-5 of the gradient's size, or no further from the
            // f64 gradient than libtorch's own f32 one is (a sum with cancellation).
            assert!(
                ours_err <= 1e-5 * scale || ours_err <= 4.0 * theirs_err,
                "{arch:?} `{name}`: {ours_err:e} from the f64 gradient (libtorch f32: {theirs_err:e}; largest {scale:e})"
            );
        }
    }
}

#[test]
fn epochs_and_a_round_are_libtorchs() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for arch in [RewardArch::Base, SAF] {
        let (mut ours, mut theirs) = (ensemble(arch, Engine::Auto), ensemble(arch, Engine::Libtorch));
        assert_same_state(&ours, &theirs, "construction");
        // 50 pairs in minibatches of 20: two whole and a partial one, three Adam steps an epoch.
        let data = dataset(50, 2);
        let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        for epoch in 0..3 {
            let (acc_a, loss_a) = ours.train_epoch(&data, &mut ra);
            let (acc_b, loss_b) = theirs.train_epoch(&data, &mut rb);
            close(&format!("{arch:?} epoch {epoch} loss"), loss_a, loss_b);
            assert_eq!(acc_a, acc_b, "{arch:?} epoch {epoch}: train accuracy");
            assert_same_state(&ours, &theirs, &format!("{arch:?} epoch {epoch}"));
        }
        // The epochs moved the weights (two untouched ensembles would agree too).
        let fresh = ensemble(arch, Engine::Libtorch);
        let moved = ours.vs.variables().iter().any(|(n, t)| {
            let f = &fresh.vs.variables()[n];
            (t - f).abs().max().double_value(&[]) > 1e-3
        });
        assert!(moved, "{arch:?}: training changed no weight");
        // A whole round: epochs until 97 % train accuracy, on pairs a reward explains.
        let learnable: Vec<Preference> = dataset(60, 3)
            .into_iter()
            .map(|mut p| {
                let ret = |o: &[f32]| o.chunks(OBS as usize).map(|s| s[0]).sum::<f32>();
                p.label = if ret(&p.obs[1]) > ret(&p.obs[0]) { Label::PreferSecond } else { Label::PreferFirst };
                p
            })
            .collect();
        let (mut ours, mut theirs) = (ensemble(arch, Engine::Auto), ensemble(arch, Engine::Libtorch));
        let (sa, sb) = (
            ours.train(&learnable, &mut ChaCha8Rng::seed_from_u64(4)),
            theirs.train(&learnable, &mut ChaCha8Rng::seed_from_u64(4)),
        );
        assert_eq!(sa.epochs, sb.epochs, "{arch:?}: epochs to the stop");
        assert!(sa.epochs < 40 && sa.accuracy >= 0.97, "{arch:?}: the round stopped on accuracy: {sa:?}");
        // Epoch after epoch (Adam steps of ~lr whatever the gradient's size) the rounding
        // differences grow: the round's last loss to 1 %.
        assert!(
            (sa.loss - sb.loss).abs() <= 1e-2 * sb.loss,
            "{arch:?}: round loss {} vs libtorch {}",
            sa.loss,
            sb.loss
        );
    }
}

/// r̂ for one row (what `LearnerCore::push` stores each step) and for many (relabelling): the
/// CPU forward gives libtorch's values to the bit, for both architectures, at this file's
/// sizes and at the presets' (256 units; cheetah's, walker's and quadruped's dimensions).
#[test]
fn predictions_are_libtorchs_to_the_bit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    let small = |arch| ensemble(arch, Engine::Auto);
    let preset = |obs: i64, act: i64, arch| {
        tch::manual_seed(obs);
        RewardEnsemble::new(RewardConfig::pebble(obs, act, arch), Device::Cpu)
    };
    let saf = RewardArch::Saf { state_embed: 20, action_embed: 4 };
    let ensembles = [
        small(RewardArch::Base),
        small(SAF),
        preset(17, 6, RewardArch::Base),
        preset(17, 6, saf),
        preset(24, 6, saf),
        preset(78, 12, RewardArch::Base),
        preset(78, 12, saf),
    ];
    for ens in &ensembles {
        let cpu = BoundEnsemble::bind(&ens.vs, &ens.cfg);
        let (od, ad) = (ens.cfg.obs_dim, ens.cfg.act_dim);
        for seed in 0..200 {
            let rows = [1, 1, 1, 2, 3, 8, 20, 600][seed % 8] as i64;
            tch::manual_seed(1000 + seed as i64);
            let obs = Vec::<f32>::try_from(Tensor::randn([rows * od], (Kind::Float, Device::Cpu))).unwrap();
            let act = Vec::<f32>::try_from(Tensor::rand([rows * ad], (Kind::Float, Device::Cpu)) * 2.0 - 1.0).unwrap();
            let theirs = ens.predict_libtorch(&obs, &act);
            let ours = cpu.predict(&obs, &act);
            assert_eq!(ens.predict(&obs, &act), ours, "auto's predict is reed's forward");
            let bad = ours.iter().zip(&theirs).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
            assert_eq!(bad, 0, "{:?} {od}/{ad}, {rows} rows, seed {seed}: {bad} differ", ens.cfg.arch);
        }
    }
}
