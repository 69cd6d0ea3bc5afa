//! REED's SPR training for the coming round on a thread of its own, beside SAC's updates
//! (`device.threads ≥ 2` on the CPU; [`ReedConfig::ahead`]).
//!
//! In line (one thread, B-Pref's and ml-reed's order) a round's SPR task trains when the round
//! begins, on every stored transition, and the run makes no step meanwhile. Ahead, it begins
//! when the previous round's answer has retrained the reward model, on the replay as it stands
//! then (a copy), while SAC goes on; the next round joins it (waiting if it is not done), and
//! then, in line, the same optimiser goes on over the transitions stored since the job began
//! (the top-up: `epochs` passes over them, split 80/20 as the rest), before the encoders are
//! copied into the reward members as the in-line round would.
//!
//! Why then: between an answer and the next round nothing changes the shared encoders (the
//! reward model trains only on answers), so the task starts from the very weights the in-line
//! round starts from. Why the top-up: without it the transitions of the steps between the
//! answer and the round (`num_interact` with a scripted teacher) reached the encoders a round
//! late, and over 3 seeds of the long walker run REED-contrastive learned worse at two threads
//! than at one (`0b70c9e`, docs/results/one_vs_two_threads.md). With it every transition is
//! trained on `epochs` times by the round that first samples it, as in line; what still
//! differs is the order: the older transitions' epochs first, the newer ones' after, where in
//! line one shuffle mixes them. The first round, which follows no answer, trains in line.
//!
//! Deterministic, and resumable exactly: the job's inputs are the SPR nets' weights at launch
//! (unchanged in the checkpoint until it is joined), the transitions there were (`total_added`
//! then: the replay only grows, [`ReedConfig::ahead`] needs one that never wraps) and a seed
//! drawn from the run's RNG; the top-up's are the job's result, the replay at the round and
//! the job's RNG where it left off. A checkpoint keeps the last two ([`AheadState`]); a
//! resumed run starts the same job again.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::cpu::CpuSpr;
use super::{Reed, ReedConfig, ReedStats, cpu_epochs, split_at_random};
use crate::replay::{BatchRows, ReplayBuffer};

/// What a checkpoint keeps of a job in flight: enough to start it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AheadState {
    /// The replay's `total_added` when the job began: it trains on those transitions.
    pub snapshot_added: u64,
    /// Its shuffles' seed.
    pub seed: u64,
    /// The run's step then (for the round's metrics).
    pub step: u64,
}

/// A checkpoint's task in flight whose transitions the resumed replay no longer holds whole.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "REED's task in flight trained on the first {snapshot} transitions; the replay holds {held} of the {added} added"
)]
pub struct AheadGone {
    snapshot: u64,
    held: usize,
    added: u64,
}

/// A round's SPR task in flight on its thread.
pub(super) struct SprJob {
    pub(super) state: AheadState,
    handle: JoinHandle<Outcome>,
}

/// What the thread gives back: the trained weights, the copy of the replay and the held-out
/// pairs (the round's end is evaluated on the caller's thread), the epochs' figures.
struct Outcome {
    cpu: CpuSpr,
    /// The pairs there were at the snapshot: those the job trained on and held out.
    pairs: usize,
    valid: Vec<(usize, usize)>,
    stats: ReedStats,
    /// Its shuffles' RNG where the job left it: the top-up's.
    rng: ChaCha8Rng,
    took: Duration,
}

/// The task in flight as the ETA sees it (`eta.rs`): what it trains on, whether it still runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskView {
    /// The transitions it trains on: the replay's `total_added` when it began.
    pub snapshot_added: u64,
    /// False once its thread is done (the next round joins it without waiting).
    pub running: bool,
}

/// A joined job's round, as the query's metrics report it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AheadRound {
    pub stats: ReedStats,
    /// The job's own duration on its thread, and the top-up's on the caller's.
    pub trained_ms: f64,
    /// Of the round's SPR steps, the top-up's (over the transitions stored since the job began).
    pub topup_steps: usize,
    /// How long the round waited for it to finish (0 when it was done).
    pub waited_ms: f64,
    /// The step the job began at: it trained on the transitions stored then.
    pub snapshot_step: u64,
}

impl Reed {
    /// Begins the coming round's SPR task on its own thread, from the reward members' shared
    /// layers (copied in first, as the in-line round does) and on the transitions stored now.
    /// Its random stream comes from the run's seed and the step, not from the run's stream,
    /// which the one-thread run does not draw from here: until the round joins the task, the
    /// run's draws (SAC's batches among them) are the one-thread run's.
    pub fn launch_ahead(
        &mut self,
        ens: &crate::reward::RewardEnsemble,
        replay: &ReplayBuffer,
        step: u64,
        run_seed: u64,
    ) {
        debug_assert!(self.ahead.is_none(), "one job at a time: the round joins it first");
        self.copy_from(ens);
        let state = AheadState { snapshot_added: replay.total_added(), seed: run_seed ^ 0x59b ^ (step << 32), step };
        self.spawn(state, replay);
    }

    /// The job a checkpoint had in flight, begun again on the resumed replay (which holds every
    /// transition the job saw, and more: it trains on the first `snapshot_added` only).
    pub fn resume_ahead(&mut self, state: AheadState, replay: &ReplayBuffer) -> Result<(), AheadGone> {
        if state.snapshot_added > replay.total_added() || replay.total_added() as usize > replay.capacity() {
            return Err(AheadGone { snapshot: state.snapshot_added, held: replay.len(), added: replay.total_added() });
        }
        self.spawn(state, replay);
        Ok(())
    }

    /// What a checkpoint writes of the job in flight, if any.
    pub fn ahead_state(&self) -> Option<AheadState> {
        self.ahead.as_ref().map(|j| j.state)
    }

    /// The job not joined yet, if any, its thread done or not.
    pub fn ahead_view(&self) -> Option<TaskView> {
        self.ahead
            .as_ref()
            .map(|j| TaskView { snapshot_added: j.state.snapshot_added, running: !j.handle.is_finished() })
    }

    /// How long this process's rounds have waited in all for a job to finish.
    pub fn ahead_waited(&self) -> Duration {
        self.ahead_waited
    }

    fn spawn(&mut self, state: AheadState, replay: &ReplayBuffer) {
        let cfg = self.cfg.clone();
        let members = self.nets.members as usize;
        let mut cpu = CpuSpr::load(self);
        let pairs = replay.k_step_pairs_as_of(cfg.k_step, state.snapshot_added);
        // (The copy is the replay's memory again for the round's length: a run that cannot
        // afford it runs with one thread.)
        let replay = replay.clone();
        let n_pairs = pairs.len();
        let handle = std::thread::Builder::new()
            .name("reed-spr".into())
            .spawn(move || {
                let started = Instant::now();
                // One core's GEMMs here; the caller's thread keeps the others.
                crate::blas::set_thread_local_threads(1);
                let mut rng = ChaCha8Rng::seed_from_u64(state.seed);
                let (train, valid) = split_at_random(pairs, &mut rng);
                let stats = cpu_epochs(&cfg, members, &mut cpu, &replay, &train, &mut rng);
                Outcome { cpu, pairs: n_pairs, valid, stats, rng, took: started.elapsed() }
            })
            .expect("spawning REED's SPR thread");
        self.ahead = Some(SprJob { state, handle });
    }

    /// The job in flight, joined (waiting for it if need be), topped up over the transitions
    /// `replay` (the run's, at the round) has stored since the job began, and put into the
    /// SPR nets: the round's figures. `None` when no job is in flight (the round trains in line).
    pub fn join_ahead(&mut self, replay: &ReplayBuffer) -> Option<AheadRound> {
        let job = self.ahead.take()?;
        let t0 = Instant::now();
        let out = match job.handle.join() {
            Ok(out) => out,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        let waited = t0.elapsed();
        self.ahead_waited += waited;
        let waited_ms = waited.as_secs_f64() * 1e3;
        let Outcome { mut cpu, pairs, mut valid, mut stats, mut rng, took } = out;
        // The top-up: the pairs of the transitions stored since (the replay only grows, and
        // keeps its episodes in the order they ended: those of the snapshot come first).
        let started = Instant::now();
        let mut all = replay.k_step_pairs(self.cfg.k_step);
        debug_assert_eq!(all[..pairs], replay.k_step_pairs_as_of(self.cfg.k_step, job.state.snapshot_added)[..]);
        let (new_train, new_valid) = split_at_random(all.split_off(pairs), &mut rng);
        // One round's step cap over both parts, as over the in-line round's one shuffle.
        let cap = self.cfg.max_steps_per_update.map(|c| c.saturating_sub(stats.steps));
        let cfg = ReedConfig { max_steps_per_update: cap, ..self.cfg.clone() };
        let members = self.nets.members as usize;
        let topup = {
            let _one_thread = crate::blas::one_thread_here();
            cpu_epochs(&cfg, members, &mut cpu, replay, &new_train, &mut rng)
        };
        if topup.steps > 0 {
            stats.steps += topup.steps;
            stats.last_loss = topup.last_loss;
        }
        cpu.store(self);
        let topup_took = started.elapsed();
        let train = pairs - valid.len() + new_train.len();
        valid.extend(new_valid);
        let sample_epochs = self.sample_epochs(train);
        let mut rows = [BatchRows::default(), BatchRows::default()];
        self.finish_round(&mut stats, replay, &valid, sample_epochs, took + topup_took, false, &mut rows);
        Some(AheadRound {
            stats,
            trained_ms: (took + topup_took).as_secs_f64() * 1e3,
            topup_steps: topup.steps,
            waited_ms,
            snapshot_step: job.state.step,
        })
    }
}
