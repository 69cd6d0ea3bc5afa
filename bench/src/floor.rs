//! `reed-bench floor`: each of the learner's CPU workloads against its GEMM floor on this CPU.
//!
//! A workload's floor is the time its matrix products alone take: every `blas::gemm` call one
//! step makes is recorded (`blas::trace`), and each distinct shape is then timed by itself,
//! warm, on the workload's thread count, in the same invocation. The floor is the sum over the
//! calls of their shapes' times; the FLOPs over it are this CPU's GEMM rate at those shapes.
//! The step's time over its floor is how far the rest of the step (elementwise passes, the
//! optimiser, copies, and products slowed by caches the step has just filled) keeps it from
//! this CPU's arithmetic. Whatever the workload does outside the products has no floor here:
//! a ratio of 1 would be a step that is all GEMM at the rate MKL reaches alone.

use std::collections::BTreeMap;
use std::time::Instant;

use reed_common::config::{Engine, Precision, SprHeads};
use reed_learner::blas::{self, GemmShape};
use reed_learner::reed::{ReedConfig, SprObjective, SprOptimizer};
use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};
use reed_learner::sac::{Sac, SacConfig};
use tch::Device;

use crate::nn;

/// One workload a CPU run trains with, as `bench/learner_speed.sh` times it beside PyTorch.
struct Workload {
    name: &'static str,
    threads: i32,
    build: fn() -> Box<dyn FnMut()>,
}

const WORKLOADS: [Workload; 7] = [
    Workload { name: "SAC update, quick (17→256×2→6, batch 256)", threads: 1, build: || sac(17, 6, 256, 256) },
    Workload { name: "SAC update, paper (24→1024×2→6, batch 512)", threads: 2, build: || sac(24, 6, 1024, 512) },
    Workload {
        name: "SPR step, cheetah (SGD, batch 12, contrastive)",
        threads: 1,
        build: || spr(17, 6, (17, 6), 12, SprOptimizer::Sgd, 1e-3),
    },
    Workload {
        name: "SPR step, quadruped (Adam, batch 128, embed 78/12)",
        threads: 1,
        build: || spr(78, 12, (78, 12), 128, SprOptimizer::Adam, 1e-4),
    },
    Workload {
        name: "reward epoch, base net, 100 pairs, M = 20",
        threads: 1,
        build: || reward(RewardArch::Base, 100, 20),
    },
    Workload {
        name: "reward epoch, SAF net, 100 pairs, M = 20",
        threads: 1,
        build: || reward(RewardArch::Saf { state_embed: 17, action_embed: 6 }, 100, 20),
    },
    Workload {
        name: "reward epoch, base net, 256 pairs, M = 128",
        threads: 1,
        build: || reward(RewardArch::Base, 256, 128),
    },
];

/// `Sac::update` as a CPU run makes it (`sac::cpu`, f32) on one random batch.
fn sac(obs: i64, act: i64, hidden: i64, batch: i64) -> Box<dyn FnMut()> {
    tch::manual_seed(0);
    let cfg = SacConfig { hidden_dim: hidden, precision: Precision::F32, ..SacConfig::dmc(obs, act, 5e-4) };
    let mut sac = Sac::new(cfg, Device::Cpu);
    let b = nn::random_batch(batch, obs, act);
    let mut step = 0u64;
    Box::new(move || {
        step += 1;
        sac.update(&b, step);
    })
}

/// `CpuSpr::step` (3 members, ml-reed's heads, contrastive at temperature 0.5) over 16 batches.
fn spr(obs: i64, act: i64, embed: (i64, i64), batch: i64, optimizer: SprOptimizer, lr: f64) -> Box<dyn FnMut()> {
    tch::manual_seed(0);
    let cfg = ReedConfig {
        objective: SprObjective::Contrastive { temperature: 0.5 },
        optimizer,
        lr,
        epochs: 1,
        batch_size: batch as usize,
        comparison_dim: 256,
        heads: SprHeads::Official,
        max_steps_per_update: None,
        k_step: 1,
        engine: Engine::Auto,
        ahead: false,
    };
    let rcfg = RewardConfig::pebble(obs, act, RewardArch::Saf { state_embed: embed.0, action_embed: embed.1 });
    let reed = reed_learner::reed::Reed::new(cfg, &rcfg, Device::Cpu);
    let rows = nn::flat_batches(&nn::spr_batches(rcfg.members as i64, batch, obs, act));
    let mut cpu = reed_learner::reed::cpu::CpuSpr::load(&reed);
    let mut i = 0;
    Box::new(move || {
        let (s, a, s2) = &rows[i % rows.len()];
        i += 1;
        cpu.step(s, a, s2, batch as usize);
    })
}

/// One `RewardEnsemble::train_epoch` (3 members, cheetah's sizes, segments of 50) on reed's step.
fn reward(arch: RewardArch, pairs: usize, batch: usize) -> Box<dyn FnMut()> {
    use rand::SeedableRng;
    tch::manual_seed(0);
    let data = nn::preferences(17, 6, pairs, 50);
    let cfg = RewardConfig { batch_size: batch, engine: Engine::Auto, ..RewardConfig::pebble(17, 6, arch) };
    let mut ens = RewardEnsemble::new(cfg, Device::Cpu);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    Box::new(move || {
        ens.train_epoch(&data, &mut rng);
    })
}

/// Median seconds of `f`, timed for at least `budget_s` and 5 calls, after 3 warm-up calls.
fn median_seconds(budget_s: f64, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let (start, mut times) = (Instant::now(), Vec::new());
    while times.len() < 5 || start.elapsed().as_secs_f64() < budget_s {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64());
    }
    nn::median(times)
}

/// Seconds of one product of this shape alone, warm (the median of repeated calls on the same
/// buffers, filled with values in [−1, 1) so no denormal slows it).
fn gemm_alone(g: &GemmShape) -> f64 {
    let fill = |n: usize, seed: u32| -> Vec<f32> {
        let mut x = seed.wrapping_mul(2_654_435_761).max(1);
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    };
    let (a, b) = (fill(g.m * g.k, 1), fill(g.k * g.n, 2));
    let mut c = fill(g.m * g.n, 3);
    let beta = if g.accumulate { 1.0 } else { 0.0 };
    median_seconds(0.02, || {
        // β = 1 repeated grows C by a bounded product each call: no overflow in a few thousand.
        blas::gemm(g.m, g.k, g.n, &a, g.a_t, &b, g.b_t, beta, &mut c);
        std::hint::black_box(&c);
    })
}

/// One measurement of a workload: its step, its products inside the step, and alone.
struct Measurement {
    step_s: f64,
    gemm_in_step_s: f64,
    floor_s: f64,
    gflop: f64,
    calls: usize,
}

fn measure(w: &Workload) -> Measurement {
    tch::set_num_threads(w.threads);
    let mut step = (w.build)();
    let step_s = median_seconds(0.5, &mut step);
    let ((), trace) = blas::trace(&mut step);
    let mut shapes: BTreeMap<GemmShape, usize> = BTreeMap::new();
    for g in &trace.calls {
        *shapes.entry(*g).or_default() += 1;
    }
    let floor_s = shapes.iter().map(|(g, n)| *n as f64 * gemm_alone(g)).sum();
    let gflop = trace.calls.iter().map(GemmShape::flops).sum::<f64>() / 1e9;
    Measurement { step_s, gemm_in_step_s: trace.seconds, floor_s, gflop, calls: trace.calls.len() }
}

/// min / median / max of `v`, formatted with `f`.
fn spread(v: &[f64], f: impl Fn(f64) -> String) -> String {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    format!("{} / **{}** / {}", f(s[0]), f(s[s.len() / 2]), f(s[s.len() - 1]))
}

pub fn floor(repeats: usize, only: &str) -> anyhow::Result<()> {
    anyhow::ensure!(repeats >= 1, "--repeats {repeats}: at least 1");
    let workloads: Vec<&Workload> = WORKLOADS.iter().filter(|w| w.name.contains(only)).collect();
    anyhow::ensure!(
        !workloads.is_empty(),
        "--only {only:?} names no workload; they are: {}",
        WORKLOADS.iter().map(|w| w.name).collect::<Vec<_>>().join("; ")
    );
    eprintln!(
        "floor: {} workloads × {repeats} repeats on {}; each step against its products timed alone",
        workloads.len(),
        blas::backend()
    );
    let mut rows: Vec<Vec<Measurement>> = workloads.iter().map(|_| Vec::new()).collect();
    // Repeats outermost, so a slow minute of the machine touches every workload alike.
    for r in 0..repeats {
        for (w, out) in workloads.iter().zip(&mut rows) {
            let m = measure(w);
            eprintln!(
                "  repeat {}: {}: {:.3} ms, floor {:.3} ms ({:.2}×)",
                r + 1,
                w.name,
                m.step_s * 1e3,
                m.floor_s * 1e3,
                m.step_s / m.floor_s
            );
            out.push(m);
        }
    }
    println!();
    println!(
        "| workload | threads | products a step | GFLOP a step | step ms (min / median / max) | GEMM floor ms | step / floor | GEMM GFLOP/s alone | products in the step / alone | outside the products |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (w, ms) in workloads.iter().zip(&rows) {
        let col = |f: fn(&Measurement) -> f64| ms.iter().map(f).collect::<Vec<f64>>();
        let median = |f: fn(&Measurement) -> f64| nn::median(col(f));
        let outside = median(|m| (m.step_s - m.gemm_in_step_s) / m.step_s);
        println!(
            "| {} | {} | {} | {:.4} | {} | {:.3} | {} | {:.1} | {:.2} | {:.0} % |",
            w.name,
            w.threads,
            ms[0].calls,
            ms[0].gflop,
            spread(&col(|m| m.step_s * 1e3), |v| format!("{v:.3}")),
            median(|m| m.floor_s * 1e3),
            spread(&col(|m| m.step_s / m.floor_s), |v| format!("{v:.2}")),
            median(|m| m.gflop / m.floor_s),
            median(|m| m.gemm_in_step_s / m.floor_s),
            outside * 100.0
        );
    }
    println!();
    println!(
        "(floor: the step's own products, each shape timed alone and warm, on the workload's threads, in this invocation; \"products in the step / alone\": their time inside the step (clocked around each call) over the floor; \"outside the products\": the step's share spent between them)"
    );
    Ok(())
}
