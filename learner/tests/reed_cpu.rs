//! The libtorch-free SPR step (`reed_cpu`) against libtorch's: the same loss, every gradient
//! and the same weights after SGD and Adam steps, for both heads and both objectives.

use reed_common::config::SprHeads;
use reed_learner::reed::cpu::CpuSpr;
use reed_learner::reed::{Reed, ReedConfig, SprObjective, SprOptimizer};
use reed_learner::reward::{RewardArch, RewardConfig};
use tch::{Device, Kind, Tensor};

fn reed(objective: SprObjective, heads: SprHeads, optimizer: SprOptimizer) -> Reed {
    let reward =
        RewardConfig { hidden: 32, ..RewardConfig::pebble(5, 3, RewardArch::Saf { state_embed: 7, action_embed: 4 }) };
    let cfg = ReedConfig {
        objective,
        optimizer,
        lr: 1e-2,
        epochs: 1,
        batch_size: 12,
        comparison_dim: if heads == SprHeads::Paper { 4 } else { 40 },
        heads,
        max_steps_per_update: None,
        k_step: 1,
        engine: reed_common::config::Engine::Auto,
        ahead: false,
    };
    Reed::new(cfg, &reward, Device::Cpu)
}

fn vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap()
}

fn assert_close(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}");
    // (A floor: some gradients are 0 in exact arithmetic — the projector's bias under the
    // official SimSiam head, whose BatchNorm removes every shift, and the predictor's bias before
    // it — and float noise in both, ~1e-5 here.)
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(0.25);
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 2e-4 * scale, "{what}: differs by {worst:e} (largest magnitude {scale:e})");
}

const CASES: [(SprObjective, SprHeads); 4] = [
    (SprObjective::SimSiam, SprHeads::Paper),
    (SprObjective::Contrastive { temperature: 0.5 }, SprHeads::Paper),
    (SprObjective::SimSiam, SprHeads::Official),
    (SprObjective::Contrastive { temperature: 0.5 }, SprHeads::Official),
];

#[test]
fn loss_and_every_gradient_match_libtorch() {
    tch::set_num_threads(1);
    for (objective, heads) in CASES {
        tch::manual_seed(11);
        let r = reed(objective, heads, SprOptimizer::Sgd);
        let d = (Kind::Float, Device::Cpu);
        let (s, a, s2) =
            (Tensor::randn([3, 12, 5], d), Tensor::rand([3, 12, 3], d) * 2.0 - 1.0, Tensor::randn([3, 12, 5], d));
        let loss = r.loss(&s, &a, &s2);
        loss.backward();
        let mut cpu = CpuSpr::load(&r);
        let ours = cpu.loss_and_grads(&vec(&s), &vec(&a), &vec(&s2), 12);
        let theirs = loss.double_value(&[]);
        assert!(
            (ours - theirs).abs() <= 1e-5 * theirs.abs().max(1.0),
            "{heads:?} {objective:?}: loss {ours} vs {theirs}"
        );
        let vars = r.vs.variables();
        assert!(vars.len() >= 14, "every parameter is checked");
        for (name, t) in vars {
            assert_close(&format!("{heads:?} {objective:?} d/d {name}"), cpu.grad(&name), &vec(&t.grad()));
        }
    }
}

#[test]
fn sgd_and_adam_steps_match_libtorchs() {
    tch::set_num_threads(1);
    for optimizer in [SprOptimizer::Sgd, SprOptimizer::Adam] {
        for (objective, heads) in CASES {
            // Adam turns a gradient that is 0 in exact arithmetic (the projector's bias under
            // the BatchNorm head) into ±lr steps whose sign is float noise, in libtorch as here:
            // the two cannot agree there beyond the first step, and need not.
            if optimizer == SprOptimizer::Adam && heads == SprHeads::Official && objective == SprObjective::SimSiam {
                continue;
            }
            tch::manual_seed(12);
            let theirs = reed(objective, heads, optimizer);
            let mut ours = reed(objective, heads, optimizer);
            ours.vs.copy(&theirs.vs).unwrap();
            let mut opt = theirs.optimizer();
            let mut cpu = CpuSpr::load(&ours);
            let d = (Kind::Float, Device::Cpu);
            for _ in 0..3 {
                let (s, a, s2) =
                    (Tensor::randn([3, 12, 5], d), Tensor::rand([3, 12, 3], d), Tensor::randn([3, 12, 5], d));
                let lt = theirs.step(&mut opt, &s, &a, &s2);
                let lo = cpu.step(&vec(&s), &vec(&a), &vec(&s2), 12);
                assert!(
                    (lt - lo).abs() <= 1e-4 * lt.abs().max(1.0),
                    "{optimizer:?} {heads:?} {objective:?}: {lo} vs {lt}"
                );
            }
            cpu.store(&ours);
            let (a, b) = (ours.vs.variables(), theirs.vs.variables());
            for (name, t) in b {
                assert_close(&format!("{optimizer:?} {heads:?} {objective:?} {name}"), &vec(&a[&name]), &vec(&t));
            }
        }
    }
}
