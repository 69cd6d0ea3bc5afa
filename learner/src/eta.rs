//! How long a run has left, by what is left of it: the steps of each phase at that phase's
//! measured cost, each feedback round still to come at its own size (REED's SPR task trains
//! `epochs` passes over every transition stored by then, so a later round costs more than an
//! earlier one), and the evaluations still to come.
//!
//! `steps_left / steps_per_s` is about 2× optimistic on REED runs: the rate so far mixes the
//! cheap seed steps and the small early rounds, while most of the SPR work lies ahead.
//!
//! [`EtaModel`] is the pure model (a schedule, rates as they are measured, the seconds left);
//! [`RunEta`] feeds it from a [`LearnerCore`]'s step, round steps and [`Profile`] — what a
//! driver's progress line calls.
//!
//! Rates are cumulative means (seconds over units of work, per kind of work), so an estimate
//! does not swing with one slow window, and with constant costs it goes down step by step.
//! A mean alone follows a lasting change of speed (a machine that other work loads or
//! frees: a matrix's neighbour run, a build; actors joining) only slowly: on issue 33's long
//! runs, two to a 2-core machine, 1000 steps took 12 s alone and 30–70 s beside a
//! neighbour's SPR rounds, and the ETA missed by up to 2× (docs/benchmarks.md). So the sum
//! is scaled by the run's [`Pace`]: the last quarter of the observed seconds (at least five
//! minutes) over what the means priced the same work at.
//! A wait (labels from a person, an evaluation out on an actor) is not work: the driver
//! reports the seconds it waited, they are left out of every rate, and no wait is predicted.
//!
//! With REED's task beside SAC (`reed::ahead`, `device.threads ≥ 2`) a step costs more while
//! the task runs on the other core than when SAC has every core: on the long walker run at
//! two threads, 11–12 ms against 7.5–8.5 ms. The task begins at each answer and runs for a
//! time that grows with the replay: a third of the steps to the next round early on, all of
//! them (and a wait at the round) late. So steps are measured apart by whether a task ran
//! (the driver observes whenever one begins or ends: [`RunEta::at_step`]), the task's own
//! seconds per sample-epoch too, and each task to come is priced at its replay's size:
//! the steps it keeps company at the rate beside, the rest at the rate alone, and what it has
//! left at its round as a wait. One mean rate over both, as before, was 18 % long at a
//! quarter of that run and 9 % at half (docs/benchmarks.md).

use std::collections::VecDeque;

use reed_common::config::{RewardSource, RunConfig};
use reed_common::runlog::{EtaRecord, files};

use crate::core::LearnerCore;
use crate::profile::{Phase, Profile};
use crate::reed::TRAIN_SPLIT;
use crate::reed::ahead::TaskView;

/// Seconds over units of work: the cumulative mean of everything measured so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MeanRate {
    seconds: f64,
    units: f64,
}

impl MeanRate {
    pub fn add(&mut self, units: f64, seconds: f64) {
        self.units += units;
        self.seconds += seconds;
    }

    /// Seconds per unit; `None` before any unit was measured.
    pub fn per_unit(&self) -> Option<f64> {
        (self.units > 0.0).then_some(self.seconds / self.units)
    }
}

/// The share of the seconds observed that [`Pace`] looks back over, and its least window:
/// long enough that one slow minute does not swing the estimate, short enough that a change
/// which lasts is followed within a quarter of the time the run has taken.
const PACE_SHARE: f64 = 0.25;
const PACE_MIN_WINDOW_S: f64 = 300.0;
/// The pace's bounds: a factor outside them says more about a stalled window than the run.
const PACE_BOUNDS: (f64, f64) = (0.25, 4.0);
/// The least seconds of work a rate must have measured before the pace compares new work with
/// it: a mean of a moment's work (the first steps after a round, a single evaluation) says
/// little of how fast the machine runs, and one such comparison held the pace at its lower
/// bound for minutes (the two-thread long run at `3136609`: −41 % at a quarter).
const PACE_MIN_BASIS_S: f64 = 30.0;

/// How fast the run goes now against its rates' means: over its most recent work (the last
/// [`PACE_SHARE`] of the seconds observed, at least [`PACE_MIN_WINDOW_S`]), the seconds it
/// took over the seconds the means, as they stood before it, priced it at. 1 at constant
/// speed; 2 when the machine has lately run at half the speed its means remember.
#[derive(Debug, Clone, Default)]
pub struct Pace {
    /// (seconds taken, seconds priced), oldest first.
    recent: VecDeque<(f64, f64)>,
    /// Their sums, kept as entries come and go.
    taken_s: f64,
    priced_s: f64,
    observed_s: f64,
}

impl Pace {
    /// Work that took `seconds` and that the means priced at `priced` seconds (work the means
    /// could not price yet, or a non-finite value, says nothing of the pace and is left out).
    pub fn add(&mut self, seconds: f64, priced: f64) {
        if !(seconds.is_finite() && priced.is_finite() && seconds >= 0.0 && priced > 0.0) {
            return;
        }
        self.observed_s += seconds;
        self.recent.push_back((seconds, priced));
        (self.taken_s, self.priced_s) = (self.taken_s + seconds, self.priced_s + priced);
        let window = (self.observed_s * PACE_SHARE).max(PACE_MIN_WINDOW_S);
        while self.recent.len() > 1 && self.taken_s - self.recent[0].0 >= window {
            if let Some((t, p)) = self.recent.pop_front() {
                (self.taken_s, self.priced_s) = (self.taken_s - t, self.priced_s - p);
            }
        }
    }

    /// Seconds taken over seconds priced in the window; 1 before anything was priced.
    pub fn factor(&self) -> f64 {
        if self.priced_s > 0.0 { (self.taken_s / self.priced_s).clamp(PACE_BOUNDS.0, PACE_BOUNDS.1) } else { 1.0 }
    }
}

/// The phases of the step loop, whose per-step costs differ: no update in the seed steps,
/// a k-NN state entropy over the replay in every unsupervised update, SAC (or PPO) after.
/// (A learning step while REED's task runs beside it is measured apart: [`EtaModel`].)
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepPhase {
    Seed,
    Unsupervised,
    Learning,
}

const STEP_PHASES: [StepPhase; 3] = [StepPhase::Seed, StepPhase::Unsupervised, StepPhase::Learning];

/// REED's SPR training per round: `epochs` passes over the training share of the replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SprWork {
    pub epochs: usize,
    pub batch_size: usize,
    /// Gradient steps per round at most (`reed.max_steps_per_update`).
    pub max_steps: Option<usize>,
}

impl SprWork {
    /// Samples a round over `transitions` trains on, epochs counted: the unit its cost is
    /// measured in (one sample through one SPR step, every member).
    pub fn sample_epochs(&self, transitions: u64) -> f64 {
        let train = (transitions as f64 * TRAIN_SPLIT).floor();
        let all = train * self.epochs as f64;
        match self.max_steps {
            Some(cap) => all.min((cap * self.batch_size) as f64),
            None => all,
        }
    }
}

/// The feedback rounds: B-Pref's schedule (`LearnerCore::due_round`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundPlan {
    /// Rounds in the whole run: the label budget over the labels per round.
    pub count: usize,
    /// The first round's step: the end of the unsupervised phase.
    pub first_step: u64,
    /// Steps from one round's beginning to the next's (`num_interact`).
    pub interact: u64,
    /// Labels asked per round (`reward_batch`) and in all (`max_feedback`).
    pub labels_per_round: usize,
    pub budget: usize,
}

impl RoundPlan {
    /// Labels in the dataset once the `round`-th round (from 0) is in: what its reward
    /// training goes over, every epoch.
    pub fn labels_after(&self, round: usize) -> usize {
        ((round + 1) * self.labels_per_round).min(self.budget)
    }
}

/// What the run is made of, as far as its duration goes.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub total_steps: u64,
    pub seed_steps: u64,
    /// The end of PEBBLE's unsupervised phase (`seed_steps` when there is none).
    pub unsup_end: u64,
    pub replay_capacity: u64,
    pub rounds: Option<RoundPlan>,
    /// REED's SPR task, when REED is on.
    pub spr: Option<SprWork>,
    /// Its rounds after the first train beside SAC (`reed::ahead`): a task begins at each
    /// round's answer that has a round after it, on the replay then, and that round joins it.
    pub spr_beside: bool,
    /// Evaluations every `eval_frequency` steps and one at the end.
    pub eval_frequency: u64,
    /// Environment steps one evaluation takes in the driver's own process (episodes × episode
    /// length); 0 where evaluations run elsewhere (actors) and cost the learner nothing.
    pub evaluation_steps: u64,
}

impl Schedule {
    /// `cfg`'s schedule; REED's epochs and batch are the task's unless `[reed]` sets them.
    pub fn of(cfg: &RunConfig, task: reed_envs::TaskName, evaluation_steps: u64) -> Schedule {
        let seed_steps = cfg.seed_steps();
        let pebble = cfg.pebble.as_ref().filter(|_| cfg.reward == RewardSource::Learned);
        let unsup_end = seed_steps + pebble.map_or(0, |p| p.num_unsup_steps);
        let rounds = pebble.map(|p| RoundPlan {
            count: if p.reward_batch == 0 { 0 } else { p.max_feedback.div_ceil(p.reward_batch) },
            first_step: unsup_end,
            interact: p.num_interact,
            labels_per_round: p.reward_batch,
            budget: p.max_feedback,
        });
        let spr = cfg.reed.as_ref().filter(|_| pebble.is_some()).map(|r| {
            let c = crate::reed::reed_config(r, task);
            SprWork { epochs: c.epochs, batch_size: c.batch_size, max_steps: c.max_steps_per_update }
        });
        Schedule {
            total_steps: cfg.num_train_steps,
            seed_steps,
            unsup_end,
            replay_capacity: cfg.replay_capacity.map_or(cfg.num_train_steps, |c| c as u64),
            rounds,
            spr,
            spr_beside: crate::core::spr_runs_ahead(cfg),
            eval_frequency: cfg.eval_frequency.max(1),
            evaluation_steps,
        }
    }

    /// The steps `[from, to)` of each phase.
    fn phase_range(&self, phase: StepPhase) -> (u64, u64) {
        let seed = self.seed_steps.min(self.total_steps);
        let unsup = self.unsup_end.clamp(seed, self.total_steps);
        match phase {
            StepPhase::Seed => (0, seed),
            StepPhase::Unsupervised => (seed, unsup),
            StepPhase::Learning => (unsup, self.total_steps),
        }
    }

    /// The phase of the step `step` (the next one the loop makes).
    pub fn phase_at(&self, step: u64) -> StepPhase {
        STEP_PHASES.into_iter().find(|&p| step < self.phase_range(p).1).unwrap_or(StepPhase::Learning)
    }

    /// How many of the steps `[from, to)` are in `phase`.
    fn steps_in(&self, phase: StepPhase, from: u64, to: u64) -> u64 {
        let (a, b) = self.phase_range(phase);
        to.min(b).saturating_sub(from.max(a))
    }

    /// The transitions stored at `step` (the replay drops its oldest past its capacity).
    pub fn replay_at(&self, step: u64) -> u64 {
        step.min(self.replay_capacity)
    }

    /// The transitions the learner's own thread trains REED's task on at the round at `step`
    /// (`previous`: the round before's step, `None` for the first): every stored one in line;
    /// beside SAC, after the first round, only those stored since the round before (the
    /// top-up, `reed::ahead`: the job on the rest ran beside the steps).
    pub fn spr_inline_transitions(&self, step: u64, previous: Option<u64>) -> u64 {
        match previous.filter(|_| self.spr_beside) {
            Some(before) => self.replay_at(step).saturating_sub(self.replay_at(before)),
            None => self.replay_at(step),
        }
    }

    /// The steps the rounds not begun yet begin at, seen from `at`: the next one
    /// `num_interact` after the last begun (the first at the end of the unsupervised phase),
    /// an overdue one now; none at or past the last step.
    pub fn rounds_to_come(&self, at: &RunPosition) -> Vec<u64> {
        let Some(plan) = self.rounds else { return Vec::new() };
        let mut next = at.last_round_step.map_or(plan.first_step, |s| s + plan.interact);
        let mut out = Vec::new();
        for _ in at.rounds_begun..plan.count {
            let begins = next.max(at.step);
            if begins >= self.total_steps {
                break;
            }
            out.push(begins);
            next = begins + plan.interact;
        }
        out
    }

    /// The tasks beside SAC still to run, seen from `at`: the one running now (its remaining
    /// share is the model's to judge) and one from each round to come that has a round after
    /// it. Each as (the transitions it trains on, the seconds it has run, the steps from now or
    /// its beginning to the round that joins it). None without [`Schedule::spr_beside`].
    pub fn tasks_to_come(&self, at: &RunPosition) -> Vec<(u64, f64, u64)> {
        if !self.spr_beside || self.spr.is_none() {
            return Vec::new();
        }
        let rounds = self.rounds_to_come(at);
        let now = at.task.zip(rounds.first()).map(|(t, &next)| (t.snapshot, t.elapsed_s, next.saturating_sub(at.step)));
        now.into_iter().chain(rounds.windows(2).map(|w| (self.replay_at(w[0]), 0.0, w[1] - w[0]))).collect()
    }

    /// Evaluations not done yet at `step`: those at the multiples of `eval_frequency` from
    /// `step` on before the last step (the one at `step` itself runs before its update), and
    /// the final one.
    pub fn evaluations_to_come(&self, step: u64) -> u64 {
        let f = self.eval_frequency;
        // Multiples m·f (m ≥ 1) up to the last step, less those before `step`.
        let periodic = (self.total_steps.saturating_sub(1) / f).saturating_sub(step.saturating_sub(1) / f);
        periodic + u64::from(step <= self.total_steps)
    }
}

/// Where the run stands, for the estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunPosition {
    /// Transitions received: the next step.
    pub step: u64,
    pub rounds_begun: usize,
    pub last_round_step: Option<u64>,
    /// Rounds begun whose labels have not been applied (their reward training is to come).
    pub rounds_unanswered: usize,
    /// REED's task beside SAC, if one runs now.
    pub task: Option<TaskInFlight>,
}

/// REED's task beside SAC, running.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskInFlight {
    /// The transitions it trains on (the replay when it began).
    pub snapshot: u64,
    /// Wall seconds since it began.
    pub elapsed_s: f64,
}

/// The seconds left, by kind of work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Remaining {
    pub steps_s: f64,
    pub spr_s: f64,
    /// Picking pairs, reward training and relabelling of the rounds to come.
    pub rounds_s: f64,
    pub evaluations_s: f64,
}

impl Remaining {
    pub fn total_s(&self) -> f64 {
        self.steps_s + self.spr_s + self.rounds_s + self.evaluations_s
    }
}

/// The schedule and the rates measured so far.
#[derive(Debug, Clone)]
pub struct EtaModel {
    pub schedule: Schedule,
    /// Seconds per step of the step loop, per [`StepPhase`] (environment, acting, the update
    /// and whatever else the loop does; not rounds, evaluations or waits); a learning step
    /// while REED's task ran beside it is not here but in `beside`.
    steps: [MeanRate; 3],
    beside: MeanRate,
    /// REED's task beside SAC: wall seconds per sample-epoch of the replay it trains on.
    task: MeanRate,
    /// Loop seconds that came with no step (carried into the next steps').
    unassigned_s: f64,
    /// Seconds per SPR sample-epoch ([`SprWork::sample_epochs`]).
    spr: MeanRate,
    /// The rest of a round — its query's pairs, reward training, relabelling — in seconds
    /// per label of the dataset it trains on ([`RoundPlan::labels_after`]): reward training,
    /// most of it, goes over every label every epoch.
    round: MeanRate,
    /// Seconds per evaluation in the driver's process (with the checkpoint it may write).
    evaluation: MeanRate,
    /// The speed of late against the means above.
    pace: Pace,
}

impl EtaModel {
    pub fn new(schedule: Schedule) -> EtaModel {
        EtaModel {
            schedule,
            steps: Default::default(),
            beside: MeanRate::default(),
            task: MeanRate::default(),
            unassigned_s: 0.0,
            spr: MeanRate::default(),
            round: MeanRate::default(),
            evaluation: MeanRate::default(),
            pace: Pace::default(),
        }
    }

    /// The run's pace: how much slower (> 1) or faster than its means it has gone of late.
    pub fn pace(&self) -> f64 {
        self.pace.factor()
    }

    /// Adds `units` of work that took `seconds` to `rate`. First the pace compares those
    /// seconds with what `rate` priced the work at before it was added.
    fn measure(rate: &mut MeanRate, pace: &mut Pace, units: f64, seconds: f64) {
        if let Some(per_unit) = rate.per_unit().filter(|_| rate.seconds >= PACE_MIN_BASIS_S) {
            pace.add(seconds, per_unit * units);
        }
        rate.add(units, seconds);
    }

    /// The step loop took `seconds` over the steps `[from, to)`, `beside` REED's task or not.
    /// An interval across a phase boundary is split by its steps in each phase.
    pub fn observe_steps(&mut self, from: u64, to: u64, seconds: f64, beside: bool) {
        let seconds = seconds.max(0.0) + std::mem::take(&mut self.unassigned_s);
        let n = to.saturating_sub(from);
        if n == 0 {
            self.unassigned_s = seconds;
            return;
        }
        for (i, phase) in STEP_PHASES.into_iter().enumerate() {
            let k = self.schedule.steps_in(phase, from, to);
            if k > 0 {
                let (k, secs) = (k as f64, seconds * k as f64 / n as f64);
                match phase {
                    // An unsupervised step's k-NN runs over every state stored, so each costs
                    // more than the last: against their mean, later ones say "slower" of a
                    // machine that is not (the pace at 1.2 by the phase's end on the long
                    // walker run, and the ETA 30 % long until a quarter of the run's seconds
                    // had passed). Its rate is measured; the pace does not hear it.
                    StepPhase::Unsupervised => self.steps[i].add(k, secs),
                    StepPhase::Learning if beside => Self::measure(&mut self.beside, &mut self.pace, k, secs),
                    _ => Self::measure(&mut self.steps[i], &mut self.pace, k, secs),
                }
            }
        }
    }

    /// REED's task beside SAC, on a replay of `snapshot` transitions, ran for `seconds`.
    /// (Not in the pace: its seconds are the steps' it ran beside, measured already.)
    pub fn observe_task(&mut self, snapshot: u64, seconds: f64) {
        if let Some(spr) = self.schedule.spr
            && seconds.is_finite()
            && seconds >= 0.0
        {
            self.task.add(spr.sample_epochs(snapshot), seconds);
        }
    }

    /// REED's SPR training took `seconds` over rounds on replays of these sizes.
    pub fn observe_spr(&mut self, replay_sizes: &[u64], seconds: f64) {
        let Some(spr) = self.schedule.spr else { return };
        let units: f64 = replay_sizes.iter().map(|&n| spr.sample_epochs(n)).sum();
        Self::measure(&mut self.spr, &mut self.pace, units, seconds);
    }

    /// The rounds `answered` (by index) had their labels applied, and rounds' pairs, reward
    /// training and relabelling took `seconds` (a round's query may be counted before its
    /// answer: the rate is over answered rounds).
    pub fn observe_rounds(&mut self, answered: std::ops::Range<usize>, seconds: f64) {
        let labels: usize = self.schedule.rounds.map_or(0, |plan| answered.map(|k| plan.labels_after(k)).sum());
        Self::measure(&mut self.round, &mut self.pace, labels as f64, seconds);
    }

    /// `evaluations` evaluations in the driver's process took `seconds`.
    pub fn observe_evaluations(&mut self, evaluations: u64, seconds: f64) {
        Self::measure(&mut self.evaluation, &mut self.pace, evaluations as f64, seconds);
    }

    /// Seconds per step of `phase`. Before a step of it was measured: for the seed phase
    /// the overall step rate; for a phase with updates the other one's (the unsupervised
    /// phase's k-NN makes it the dearer of the two), never the seed steps', which make no
    /// update and are ten to a hundred times cheaper. `None` with nothing to go on: an ETA
    /// made of seed steps alone would be minutes short.
    fn step_cost(&self, phase: StepPhase) -> Option<f64> {
        let rate = |p: StepPhase| self.steps[p as usize].per_unit();
        rate(phase).or_else(|| match phase {
            StepPhase::Seed => {
                let mut all = MeanRate::default();
                self.steps.iter().for_each(|r| all.add(r.units, r.seconds));
                all.per_unit()
            }
            // (Learning beside REED's task or not: the same update on fewer cores or more.)
            StepPhase::Unsupervised => rate(StepPhase::Learning).or_else(|| self.beside.per_unit()),
            StepPhase::Learning => self.beside.per_unit().or_else(|| rate(StepPhase::Unsupervised)),
        })
    }

    /// Seconds per learning step beside REED's task: the alone rate until one is measured.
    fn beside_cost(&self) -> Option<f64> {
        self.beside.per_unit().or_else(|| self.step_cost(StepPhase::Learning))
    }

    /// The task's wall seconds per sample-epoch: until one is measured, the in-line SPR
    /// rate's (the same training on the learner's thread).
    fn task_cost(&self, sac_batch: usize) -> Option<f64> {
        self.task.per_unit().or_else(|| self.spr_cost(sac_batch))
    }

    /// Seconds per SPR sample-epoch. Before the first round measured it: one sample-epoch
    /// costs what one sample of a learning-phase update does, the step loop's seconds per
    /// step over the update's batch (`sac_batch`) — the same order of work per sample, an
    /// under-estimate (a third of the measured SPR rate on the quick cheetah preset on a
    /// CPU: SPR's minibatches of 12 carry more overhead per sample than SAC's of 256).
    /// `None` with neither.
    fn spr_cost(&self, sac_batch: usize) -> Option<f64> {
        self.spr.per_unit().or_else(|| Some(self.step_cost(StepPhase::Learning)? / sac_batch.max(1) as f64))
    }

    /// The seconds left from `at`, by kind of work; `None` before a step of the kind left was
    /// measured.
    ///
    /// Fallbacks before a rate is measured: a step phase as in [`EtaModel::step_cost`]
    /// (`None` while only seed steps are measured and steps with updates remain); SPR as in
    /// [`EtaModel::spr_cost`]; a round's rest costs nothing (it is small beside SPR and
    /// the steps; measured from the first answered round on); an evaluation costs its
    /// environment steps at the seed phase's rate (env stepping with no update), nothing if
    /// that is unmeasured too. Every part is scaled by the run's [`Pace`].
    pub fn remaining(&self, at: &RunPosition, sac_batch: usize) -> Option<Remaining> {
        let s = &self.schedule;
        let mut steps_s = 0.0;
        for phase in STEP_PHASES {
            let left = s.steps_in(phase, at.step, s.total_steps);
            if left > 0 {
                steps_s += left as f64 * self.step_cost(phase)?;
            }
        }
        let to_come = s.rounds_to_come(at);
        let spr_s = match s.spr {
            Some(spr) if !to_come.is_empty() => {
                let cost = self.spr_cost(sac_batch).unwrap_or(0.0);
                let before = std::iter::once(at.last_round_step).chain(to_come.iter().map(|&r| Some(r)));
                to_come.iter().zip(before).map(|(&r, b)| cost * spr.sample_epochs(s.spr_inline_transitions(r, b))).sum()
            }
            _ => 0.0,
        };
        // The rounds whose labels are still to be trained on: those out and those to come.
        let to_answer = at.rounds_begun.saturating_sub(at.rounds_unanswered)..at.rounds_begun + to_come.len();
        let labels: usize = s.rounds.map_or(0, |plan| to_answer.map(|k| plan.labels_after(k)).sum());
        let rounds_s = self.round.per_unit().unwrap_or(0.0) * labels as f64;
        let evaluation_cost = self.evaluation.per_unit().unwrap_or_else(|| {
            let seed_rate = self.steps[StepPhase::Seed as usize].per_unit().unwrap_or(0.0);
            s.evaluation_steps as f64 * seed_rate
        });
        let evaluations_s = evaluation_cost * s.evaluations_to_come(at.step) as f64;
        // The tasks beside SAC: the steps each keeps company cost the rate beside (the steps
        // above are at the rate alone), and what one has left at its round, the round waits.
        let (mut beside_s, mut wait_s) = (0.0, 0.0);
        if let (Some(spr), Some(alone), Some(with), Some(per)) =
            (s.spr, self.step_cost(StepPhase::Learning), self.beside_cost(), self.task_cost(sac_batch))
            && with > 0.0
        {
            for (snapshot, elapsed_s, steps) in s.tasks_to_come(at) {
                let left_s = (per * spr.sample_epochs(snapshot) - elapsed_s).max(0.0);
                let company = (left_s / with).min(steps as f64);
                beside_s += company * (with - alone);
                wait_s += left_s - company * with;
            }
        }
        let pace = self.pace.factor();
        Some(Remaining {
            steps_s: (steps_s + beside_s) * pace,
            spr_s: (spr_s + wait_s) * pace,
            rounds_s: rounds_s * pace,
            evaluations_s: evaluations_s * pace,
        })
    }

    /// [`EtaModel::remaining`]'s total.
    pub fn remaining_s(&self, at: &RunPosition, sac_batch: usize) -> Option<f64> {
        self.remaining(at, sac_batch).map(|r| r.total_s())
    }
}

/// Where a run's evaluations run: in the driver's process (`reed-local`: they take its time)
/// or on actors (`reed-learner serve`: the learner goes on, or waits, which is not work).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Evaluations {
    InProcess,
    Elsewhere,
}

/// What the core had done at an observation: running totals since the core opened.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Totals {
    step: u64,
    wall_s: f64,
    /// Wall seconds of the step loop: the profile's wall less rounds, evaluations and waits.
    loop_s: f64,
    /// REED's SPR training in line, and (within it) rounds' waits for the task beside SAC.
    spr_s: f64,
    spr_waited_s: f64,
    /// That task, if one is in flight.
    task: Option<TaskView>,
    round_s: f64,
    evaluation_s: f64,
    rounds_begun: usize,
    rounds_answered: usize,
    evaluations: u64,
}

/// An [`EtaModel`] fed from a [`LearnerCore`]: call [`RunEta::observe`] at each progress
/// line (or more often), then [`RunEta::remaining_s`].
#[derive(Debug, Clone)]
pub struct RunEta {
    pub model: EtaModel,
    /// The step the core opened at (a resumed run's evaluation there was done before).
    start_step: u64,
    last: Totals,
    /// The task beside SAC being timed: its replay's transitions and the wall it was first
    /// seen running at.
    task_began: Option<(u64, f64)>,
    sac_batch: usize,
    /// The run directory [`RunEta::estimate`] writes `eta.json` to, if any.
    record_to: Option<std::path::PathBuf>,
    /// Whether writing it failed once (said once on stderr; the run goes on without it).
    record_failed: bool,
}

impl RunEta {
    pub fn new(core: &LearnerCore, evaluations: Evaluations) -> RunEta {
        let cfg = core.config();
        let evaluation_steps = match evaluations {
            Evaluations::InProcess => cfg.num_eval_episodes as u64 * core.dims().episode_len as u64,
            Evaluations::Elsewhere => 0,
        };
        let model = EtaModel::new(Schedule::of(cfg, core.task(), evaluation_steps));
        let sac_batch = core.sac().map_or(256, |s| s.cfg.batch_size);
        let start_step = core.step();
        let last = Self::totals(core, start_step, 0.0);
        // (A resumed run's task in flight began again as the core opened.)
        let task_began = last.task.filter(|t| t.running).map(|t| (t.snapshot_added, last.wall_s));
        RunEta { model, start_step, last, task_began, sac_batch, record_to: None, record_failed: false }
    }

    /// Each [`RunEta::estimate`] also written to `run_dir/eta.json` ([`EtaRecord`]), where
    /// `reed-exp status` reads a run in flight's own estimate.
    pub fn recording(mut self, run_dir: &std::path::Path) -> RunEta {
        self.record_to = Some(run_dir.to_path_buf());
        self
    }

    /// The core's totals now; `waited_s`: seconds the driver has waited since the core
    /// opened (labels from a person, an evaluation out), which are no kind of work.
    fn totals(core: &LearnerCore, start_step: u64, waited_s: f64) -> Totals {
        let p: &Profile = &core.profile;
        let secs = |phases: &[Phase]| phases.iter().map(|&ph| p.spent(ph).as_secs_f64()).sum::<f64>();
        let spr_s = secs(&[Phase::Spr]);
        let round_s = secs(&[Phase::Query, Phase::Teacher, Phase::RewardTraining, Phase::Relabel]);
        let evaluation_s = secs(&[Phase::Evaluation, Phase::Checkpoint]);
        let rounds_begun = core.round_steps().len();
        let step = core.step();
        // The evaluation at a multiple of the frequency runs before that step's update: done
        // once the step is past it (the one at the start step was done before a resume).
        let f = core.config().eval_frequency.max(1);
        let evaluations = (step.saturating_sub(1) / f).saturating_sub(start_step / f);
        let wall_s = p.wall().as_secs_f64();
        Totals {
            step,
            wall_s,
            // (Less what no step costs: the critic's reset, a task's launch.)
            loop_s: wall_s - spr_s - round_s - evaluation_s - waited_s - p.once().as_secs_f64(),
            spr_s,
            spr_waited_s: core.spr_waited_s(),
            task: core.spr_beside(),
            round_s,
            evaluation_s,
            rounds_begun,
            rounds_answered: rounds_begun - usize::from(core.pending_query().is_some()).min(rounds_begun),
            evaluations,
        }
    }

    /// Takes in what the core did since the last observation. `waited_s`: the seconds the
    /// driver has waited in all since the core opened (0 for `reed-local`, which never
    /// waits; the learner service's time held for labels and before its first actor).
    pub fn observe(&mut self, core: &LearnerCore, waited_s: f64) {
        let now = Self::totals(core, self.start_step, waited_s);
        let last = std::mem::replace(&mut self.last, now);
        let m = &mut self.model;
        // (The steps since the last observation ran beside a task if one ran then: a driver
        // that calls `at_step` observes each change.)
        let beside = last.task.is_some_and(|t| t.running);
        m.observe_steps(last.step, now.step, now.loop_s - last.loop_s, beside);
        let running = now.task.filter(|t| t.running).map(|t| t.snapshot_added);
        if let Some((snapshot, began_s)) = self.task_began
            && running != Some(snapshot)
        {
            // Its thread is done, or the round joined it (after a wait, if it ran late).
            m.observe_task(snapshot, now.wall_s - began_s);
            self.task_began = None;
        }
        if let (None, Some(snapshot)) = (self.task_began, running) {
            self.task_began = Some((snapshot, now.wall_s));
        }
        if now.rounds_begun > last.rounds_begun {
            let steps = core.round_steps();
            let sizes: Vec<u64> = (last.rounds_begun..now.rounds_begun)
                .map(|i| m.schedule.spr_inline_transitions(steps[i], i.checked_sub(1).map(|j| steps[j])))
                .collect();
            // (A wait for the task beside is the task's time, not the top-up's.)
            m.observe_spr(&sizes, (now.spr_s - last.spr_s) - (now.spr_waited_s - last.spr_waited_s));
        }
        m.observe_rounds(
            last.rounds_answered.min(now.rounds_answered)..now.rounds_answered,
            now.round_s - last.round_s,
        );
        m.observe_evaluations(
            now.evaluations - last.evaluations.min(now.evaluations),
            now.evaluation_s - last.evaluation_s,
        );
    }

    /// Observes where a step's cost changes — a phase begins; REED's task beside SAC begins
    /// or ends — so that no interval the model measures mixes two costs. A driver calls it
    /// after each step (or batch of steps); `waited_s` as for [`RunEta::observe`].
    pub fn at_step(&mut self, core: &LearnerCore, waited_s: f64) {
        let s = &self.model.schedule;
        // (By its replay: a round that waited for one task may begin the next before a step.)
        let running = |t: Option<TaskView>| t.filter(|t| t.running).map(|t| t.snapshot_added);
        if s.phase_at(core.step()) != s.phase_at(self.last.step)
            || running(core.spr_beside()) != running(self.last.task)
        {
            self.observe(core, waited_s);
        }
    }

    /// The seconds left as of the last observation's rates, from where the core is now.
    pub fn remaining(&self, core: &LearnerCore) -> Option<Remaining> {
        let rounds = core.round_steps();
        let wall_s = core.profile.wall().as_secs_f64();
        let at = RunPosition {
            step: core.step(),
            rounds_begun: rounds.len(),
            last_round_step: rounds.last().copied(),
            rounds_unanswered: usize::from(core.pending_query().is_some()),
            task: self.task_began.map(|(snapshot, began_s)| TaskInFlight { snapshot, elapsed_s: wall_s - began_s }),
        };
        self.model.remaining(&at, self.sac_batch)
    }

    pub fn remaining_s(&self, core: &LearnerCore) -> Option<f64> {
        self.remaining(core).map(|r| r.total_s())
    }

    /// [`RunEta::remaining_s`], what a progress line prints; with [`RunEta::recording`], also
    /// written to the run's `eta.json`. A write that fails is said once on stderr and the run
    /// goes on: the file is a hint for `status`, the log has every estimate.
    pub fn estimate(&mut self, core: &LearnerCore) -> Option<f64> {
        let parts = self.remaining(core)?;
        let remaining_s = parts.total_s();
        // (`RUST_LOG=reed_learner::eta=debug`: what the estimate is made of, per line.)
        let m = &self.model;
        tracing::debug!(
            step = core.step(),
            steps_s = parts.steps_s,
            spr_s = parts.spr_s,
            rounds_s = parts.rounds_s,
            evaluations_s = parts.evaluations_s,
            pace = m.pace(),
            learning_ms = m.steps[StepPhase::Learning as usize].per_unit().map(|s| s * 1e3),
            beside_ms = m.beside.per_unit().map(|s| s * 1e3),
            task_us_per_sample_epoch = m.task.per_unit().map(|s| s * 1e6),
            spr_us_per_sample_epoch = m.spr.per_unit().map(|s| s * 1e6),
            "ETA"
        );
        if let Some(dir) = &self.record_to {
            let record = EtaRecord {
                step: core.step(),
                total_steps: core.config().num_train_steps,
                remaining_s,
                pace: self.model.pace(),
                written_unix_s: EtaRecord::now_unix_s(),
            };
            if let Err(e) = record.write(dir)
                && !std::mem::replace(&mut self.record_failed, true)
            {
                let path = dir.join(files::ETA);
                tracing::warn!("writing {}: {e} (the ETA stays in the log; status goes without it)", path.display());
            }
        }
        Some(remaining_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quick REED schedule's shape: 30k steps, 1000 seed, unsupervised to 5000, five
    /// rounds 5000 steps apart, SPR at cheetah's 20 epochs of batch 12, evaluations run
    /// elsewhere.
    fn quick_reed() -> Schedule {
        Schedule {
            total_steps: 30_000,
            seed_steps: 1000,
            unsup_end: 5000,
            replay_capacity: 30_000,
            rounds: Some(RoundPlan { count: 5, first_step: 5000, interact: 5000, labels_per_round: 20, budget: 100 }),
            spr: Some(SprWork { epochs: 20, batch_size: 12, max_steps: None }),
            spr_beside: false,
            eval_frequency: 2500,
            evaluation_steps: 0,
        }
    }

    /// With REED's task beside SAC (`device.threads ≥ 2`) a learning step costs more while
    /// a task runs than when SAC has every core. Each task to come is priced at its replay:
    /// the steps it keeps company at the rate beside, the others at the rate alone, and what
    /// it has left at its round as that round's wait.
    #[test]
    fn steps_beside_reeds_task_are_priced_by_the_tasks_to_come() {
        let s = Schedule { spr_beside: true, ..quick_reed() };
        assert_eq!(
            (s.phase_at(999), s.phase_at(1000), s.phase_at(5000)),
            (StepPhase::Seed, StepPhase::Unsupervised, StepPhase::Learning)
        );
        // Its rounds after the first train in line on the transitions since the round before.
        assert_eq!(s.spr_inline_transitions(5000, None), 5000);
        assert_eq!(s.spr_inline_transitions(15_000, Some(10_000)), 5000);
        let mut m = EtaModel::new(s.clone());
        m.observe_steps(0, 1000, 1.0, false);
        m.observe_steps(1000, 5000, 16.0, false);
        // The first round in line: 5000 transitions (80 000 sample-epochs) in 40 s. Its task
        // on them ran 2000 steps, 10 ms each beside it (0.25 ms a sample-epoch); then 5 ms
        // a step alone.
        m.observe_spr(&[5000], 40.0);
        m.observe_steps(5000, 7000, 20.0, true);
        m.observe_task(5000, 20.0);
        m.observe_steps(7000, 8000, 5.0, false);
        let at = RunPosition { step: 8000, ..after_first_round(8000) };
        // Tasks from the answers at 10 000, 15 000 and 20 000 (none after the last round, at
        // 25 000): 40 s (4000 steps beside), 60 s and 80 s (5000 steps beside, the whole
        // interval, then waits of 10 s and 30 s at their rounds).
        assert_eq!(s.tasks_to_come(&at), [(10_000, 0.0, 5000), (15_000, 0.0, 5000), (20_000, 0.0, 5000)]);
        let left = m.remaining(&at, 256).unwrap();
        assert!(close(left.steps_s, 22_000.0 * 0.005 + (4000.0 + 5000.0 + 5000.0) * 0.005), "{left:?}");
        assert!(
            close(left.spr_s, 4.0 * 40.0 + 10.0 + 30.0),
            "four top-ups of 5000 transitions, and the waits: {left:?}"
        );
        // A task running since 10 s: 30 s left, 3000 of its 4000 steps to the round beside it.
        let task = Some(TaskInFlight { snapshot: 10_000, elapsed_s: 10.0 });
        let at = RunPosition { step: 11_000, rounds_begun: 2, last_round_step: Some(10_000), task, ..at };
        assert_eq!(s.tasks_to_come(&at), [(10_000, 10.0, 4000), (15_000, 0.0, 5000), (20_000, 0.0, 5000)]);
        let left = m.remaining(&at, 256).unwrap();
        assert!(close(left.steps_s, 19_000.0 * 0.005 + (3000.0 + 5000.0 + 5000.0) * 0.005), "{left:?}");
        // Before a step alone is measured, those steps cost the rate beside; without the task
        // beside there is no task to price, and a round trains on every stored transition.
        let mut early = EtaModel::new(s);
        early.observe_steps(1000, 5000, 16.0, false);
        early.observe_steps(5000, 6000, 10.0, true);
        let at = RunPosition { step: 6000, ..after_first_round(6000) };
        assert!(close(early.remaining(&at, 256).unwrap().steps_s, 24_000.0 * 0.010));
        let one = Schedule { spr_beside: false, ..quick_reed() };
        assert!(one.tasks_to_come(&at).is_empty());
        assert_eq!(one.spr_inline_transitions(15_000, Some(10_000)), 15_000, "in line: every stored one");
    }

    /// A long REED run at two threads, simulated at constant costs shaped like the long walker
    /// run's (docs/benchmarks.md): 8 ms a step alone, 12 ms beside the task, which runs a
    /// third of the interval at the first answer and the whole of it (and a wait) by the last.
    /// Once a task has been timed the ETA is the time left (within 0.1 %: a task's last step
    /// is whole in the simulation, and the model prices its share).
    #[test]
    fn on_a_run_with_reeds_task_beside_sac_the_eta_holds() {
        let s = Schedule { spr_beside: true, evaluation_steps: 0, ..long_reed() };
        let costs = Costs {
            seed: 0.001,
            unsup: 0.015,
            learning: 0.008,
            spr_per_sample_epoch: 0.00004,
            round_rest_per_label: 0.01,
            evaluation: 2.0,
            beside: 0.012,
            task_per_sample_epoch: 0.00012,
        };
        let (plan, spr) = (s.rounds.unwrap(), s.spr.unwrap());
        let task_s = |n: u64| costs.task_per_sample_epoch * spr.sample_epochs(n);
        let interval_s = plan.interact as f64 * costs.beside;
        assert!(task_s(10_000) < interval_s / 2.0 && task_s(58_000) > interval_s, "the shape above");
        let seen = simulate(&s, &costs, 1000);
        for &(step, eta, left) in seen.iter().filter(|(t, ..)| *t >= 17_000) {
            let err = eta.unwrap() / left - 1.0;
            assert!(
                err.abs() < 1e-3,
                "step {step}: ETA {:.0} s, {left:.0} s left ({:+.1} %)",
                eta.unwrap(),
                err * 100.0
            );
        }
    }

    /// Work that a rate of a moment's work priced (a step that carried a one-off second) does
    /// not set the pace; once the rate has measured `PACE_MIN_BASIS_S` of work, it does.
    #[test]
    fn a_rate_of_a_moments_work_does_not_set_the_pace() {
        let mut m = EtaModel::new(quick_reed());
        m.observe_steps(5000, 5001, 1.0, false);
        m.observe_steps(5001, 6000, 999.0 * 0.004, false);
        assert_eq!(m.pace(), 1.0, "4 ms steps against a mean of 1 s: not compared");
        m.observe_steps(6000, 16_000, 40.0, false);
        assert_eq!(m.pace(), 1.0);
        m.observe_steps(16_000, 17_000, 8.0, false);
        assert!(m.pace() > 1.9, "twice the mean of 45 s of work: {}", m.pace());
    }

    /// The long REED schedule's shape: 100k steps, 1000 seed, unsupervised to 10 000, ten
    /// rounds 6000 steps apart, SPR at 20 epochs of batch 12, evaluations every 5000 steps of
    /// 10 000 env steps in process.
    fn long_reed() -> Schedule {
        Schedule {
            total_steps: 100_000,
            seed_steps: 1000,
            unsup_end: 10_000,
            replay_capacity: 100_000,
            rounds: Some(RoundPlan {
                count: 10,
                first_step: 10_000,
                interact: 6000,
                labels_per_round: 10,
                budget: 100,
            }),
            spr: Some(SprWork { epochs: 20, batch_size: 12, max_steps: None }),
            spr_beside: false,
            eval_frequency: 5000,
            evaluation_steps: 10_000,
        }
    }

    fn after_first_round(step: u64) -> RunPosition {
        RunPosition { step, rounds_begun: 1, last_round_step: Some(5000), rounds_unanswered: 0, task: None }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn the_rounds_to_come_grow_with_the_replay_and_dominate_a_reed_run() {
        let mut m = EtaModel::new(quick_reed());
        // 4 ms a step in every phase; the first round's SPR took 40 s over 5000 transitions
        // (4000 train × 20 epochs = 80 000 sample-epochs: 0.5 ms each); its rest 2 s over 20
        // labels.
        m.observe_steps(0, 6000, 24.0, false);
        m.observe_spr(&[5000], 40.0);
        m.observe_rounds(0..1, 2.0);
        let r = m.remaining(&after_first_round(6000), 256).unwrap();
        // Steps: 24 000 × 4 ms. SPR: rounds at 10k … 25k, 0.8 × 20 × 70 000 = 1 120 000
        // sample-epochs × 0.5 ms. Rests: 40 + 60 + 80 + 100 labels × 0.1 s.
        assert!(close(r.steps_s, 96.0), "{r:?}");
        assert!(close(r.spr_s, 560.0), "{r:?}");
        assert!(close(r.rounds_s, 28.0), "{r:?}");
        assert_eq!(r.evaluations_s, 0.0);
        assert!(close(r.total_s(), 684.0), "{r:?}");
        // The rate-so-far ETA: 6000 steps in 66 s, 24 000 left → 264 s, 2.5× short.
        let naive = 24_000.0 / (6000.0 / 66.0);
        assert!(close(naive, 264.0));
        assert!(r.total_s() > 2.0 * naive, "{} vs {naive}", r.total_s());
    }

    #[test]
    fn a_run_without_reed_is_the_step_rates_eta() {
        // PEBBLE: rounds of 50 ms (20 labels) beside 4 ms steps.
        let mut m = EtaModel::new(Schedule { spr: None, ..quick_reed() });
        m.observe_steps(0, 6000, 24.0, false);
        m.observe_rounds(0..1, 0.05);
        let eta = m.remaining_s(&after_first_round(6000), 256).unwrap();
        let naive = 24_000.0 / (6000.0 / 24.05);
        assert!((eta / naive - 1.0).abs() < 0.01, "{eta} vs {naive}");
        // SAC on the true reward: exactly the steps left at the step rate.
        let mut m = EtaModel::new(Schedule { rounds: None, spr: None, unsup_end: 1000, ..quick_reed() });
        m.observe_steps(0, 6000, 24.0, false);
        let at = RunPosition { step: 6000, rounds_begun: 0, last_round_step: None, rounds_unanswered: 0, task: None };
        assert!(close(m.remaining_s(&at, 256).unwrap(), 96.0));
    }

    /// Constant costs per unit of work, for a simulated run.
    struct Costs {
        seed: f64,
        unsup: f64,
        learning: f64,
        spr_per_sample_epoch: f64,
        round_rest_per_label: f64,
        evaluation: f64,
        /// With [`Schedule::spr_beside`]: a learning step while REED's task runs beside it,
        /// and the task's wall seconds per sample-epoch of its replay.
        beside: f64,
        task_per_sample_epoch: f64,
    }

    /// A run of `s` at `costs`, as `reed-local` makes it (before each step: the evaluation if
    /// due, the round if due — joining the task beside, waiting for what it has left, and
    /// beginning the next; then the step), observed every `every` steps and wherever a task
    /// begins or ends ([`RunEta::at_step`]). Returns (step, the model's ETA, the true seconds
    /// left) at each observation every `every` steps.
    fn simulate(s: &Schedule, costs: &Costs, every: u64) -> Vec<(u64, Option<f64>, f64)> {
        simulate_at(s, costs, every, &|_| 1.0).into_iter().map(|(step, eta, left, _)| (step, eta, left)).collect()
    }

    /// What a simulated run did since the model's last observation.
    #[derive(Default)]
    struct Since {
        step: u64,
        loop_s: f64,
        /// Whether a task ran beside those steps.
        beside: bool,
        replay_sizes: Vec<u64>,
        spr_s: f64,
        answered: std::ops::Range<usize>,
        rest_s: f64,
        evaluations: u64,
        evaluation_s: f64,
        /// Tasks that ended: (their replay, their wall seconds).
        tasks: Vec<(u64, f64)>,
    }

    impl Since {
        /// Into the model, as [`RunEta::observe`] puts it; then a fresh interval from `step`.
        fn observe(&mut self, m: &mut EtaModel, step: u64, rounds: usize, beside: bool) {
            m.observe_steps(self.step, step, self.loop_s, self.beside);
            if !self.replay_sizes.is_empty() {
                m.observe_spr(&self.replay_sizes, self.spr_s);
            }
            m.observe_rounds(self.answered.clone(), self.rest_s);
            m.observe_evaluations(self.evaluations, self.evaluation_s);
            self.tasks.iter().for_each(|&(snapshot, wall_s)| m.observe_task(snapshot, wall_s));
            *self = Since { step, beside, answered: rounds..rounds, ..Since::default() };
        }
    }

    /// [`simulate`] on a machine whose speed changes: every cost at step t times `slowdown(t)`;
    /// each observation with the model's pace too.
    fn simulate_at(
        s: &Schedule,
        costs: &Costs,
        every: u64,
        slowdown: &dyn Fn(u64) -> f64,
    ) -> Vec<(u64, Option<f64>, f64, f64)> {
        let mut m = EtaModel::new(s.clone());
        let (plan, spr) = (s.rounds.unwrap(), s.spr.unwrap());
        let (mut clock, mut rounds, mut seen) = (0.0, Vec::<u64>::new(), Vec::new());
        let mut since = Since::default();
        // The task beside SAC: its replay, the seconds it has left and those it has run.
        let mut task: Option<(u64, f64, f64)> = None;
        for t in 0..s.total_steps {
            let x = slowdown(t);
            if t > 0 && t % s.eval_frequency == 0 {
                clock += costs.evaluation * x;
                since.evaluations += 1;
                since.evaluation_s += costs.evaluation * x;
            }
            let due = plan.first_step + rounds.len() as u64 * plan.interact;
            let was = task.map(|(snapshot, ..)| snapshot);
            if rounds.len() < plan.count && t == due {
                if let Some((snapshot, left_s, ran_s)) = task.take() {
                    // The round waits for it (the wait is the task's time, not the top-up's).
                    clock += left_s;
                    since.tasks.push((snapshot, ran_s + left_s));
                }
                let inline = s.spr_inline_transitions(t, rounds.last().copied());
                let spr_s = costs.spr_per_sample_epoch * spr.sample_epochs(inline) * x;
                let rest_s = costs.round_rest_per_label * plan.labels_after(rounds.len()) as f64 * x;
                clock += spr_s + rest_s;
                since.replay_sizes.push(inline);
                since.spr_s += spr_s;
                since.answered.end = rounds.len() + 1;
                since.rest_s += rest_s;
                rounds.push(t);
                if s.spr_beside && rounds.len() < plan.count && t + plan.interact < s.total_steps {
                    let n = s.replay_at(t);
                    task = Some((n, costs.task_per_sample_epoch * spr.sample_epochs(n) * x, 0.0));
                }
            }
            if task.map(|(snapshot, ..)| snapshot) != was {
                since.observe(&mut m, t, rounds.len(), task.is_some());
            }
            let step_s = if t < s.seed_steps {
                costs.seed
            } else if t < s.unsup_end {
                costs.unsup
            } else if task.is_some() {
                costs.beside
            } else {
                costs.learning
            } * x;
            clock += step_s;
            since.loop_s += step_s;
            let mut changed = false;
            if let Some((snapshot, left_s, ran_s)) = &mut task {
                (*left_s, *ran_s) = (*left_s - step_s, *ran_s + step_s);
                if *left_s <= 0.0 {
                    since.tasks.push((*snapshot, *ran_s));
                    (task, changed) = (None, true);
                }
            }
            if changed || (t + 1) % every == 0 {
                since.observe(&mut m, t + 1, rounds.len(), task.is_some());
            }
            if (t + 1) % every == 0 {
                let at = RunPosition {
                    step: t + 1,
                    rounds_begun: rounds.len(),
                    last_round_step: rounds.last().copied(),
                    rounds_unanswered: 0,
                    task: task.map(|(snapshot, _, ran_s)| TaskInFlight { snapshot, elapsed_s: ran_s }),
                };
                seen.push((t + 1, m.remaining_s(&at, 256), clock, m.pace()));
            }
        }
        clock += costs.evaluation * slowdown(s.total_steps); // the final one
        seen.into_iter().map(|(step, eta, at, pace)| (step, eta, clock - at, pace)).collect()
    }

    #[test]
    fn at_constant_costs_the_eta_goes_down_step_by_step_and_is_the_time_left() {
        let s = Schedule { evaluation_steps: 5000, ..quick_reed() };
        let costs = Costs {
            seed: 0.0005,
            unsup: 0.006,
            learning: 0.004,
            spr_per_sample_epoch: 0.0005,
            round_rest_per_label: 0.1,
            evaluation: 3.0,
            beside: 0.0,
            task_per_sample_epoch: 0.0,
        };
        let seen = simulate(&s, &costs, 1000);
        // Every kind of work is measured once by the observation at 6000 (seed steps at
        // 1000, an evaluation at 3000, unsupervised steps, the first round and learning
        // steps at 6000); from there the estimate is exact, and falls at each line.
        let measured: Vec<(u64, f64, f64)> = seen
            .iter()
            .filter(|(step, ..)| *step >= 6000)
            .map(|&(step, eta, left)| (step, eta.unwrap(), left))
            .collect();
        assert_eq!(measured.len(), 25);
        for (step, eta, left) in &measured {
            assert!((eta - left).abs() < 1e-6, "step {step}: ETA {eta}, {left} left");
        }
        for w in measured.windows(2) {
            assert!(w[1].1 < w[0].1, "the ETA went up: {:?} then {:?}", w[0], w[1]);
        }
        // Before, the fallbacks stand in once a step with an update is measured; at 1000,
        // with seed steps alone, there is no estimate.
        assert_eq!(seen[0], (1000, None, seen[0].2));
        assert!(seen[1..].iter().all(|(_, eta, _)| eta.is_some_and(|s| s.is_finite() && s > 0.0)));
    }

    #[test]
    fn a_lasting_change_of_speed_is_followed_within_a_quarter_of_the_run() {
        // A long REED run's shape at a long run's costs (~70 minutes): 100k steps, SPR at
        // cheetah's 20 epochs, rounds every 6000 steps from 10 000; the machine at half speed
        // from 30 % to 60 % of the steps (a neighbour's SPR rounds, a build), then alone.
        let s = long_reed();
        let costs = Costs {
            seed: 0.001,
            unsup: 0.02,
            learning: 0.013,
            spr_per_sample_epoch: 0.00002,
            round_rest_per_label: 0.02,
            evaluation: 2.0,
            beside: 0.0,
            task_per_sample_epoch: 0.0,
        };
        let slow = |t: u64| if (30_000..60_000).contains(&t) { 2.0 } else { 1.0 };
        let seen = simulate_at(&s, &costs, 1000, &slow);
        let at = |step: u64| *seen.iter().find(|(t, ..)| *t == step).unwrap();
        // (ETA with the pace, and the means' alone) over the time left, less 1.
        let err = |step: u64| {
            let (_, eta, left, pace) = at(step);
            (eta.unwrap() / left - 1.0, eta.unwrap() / pace / left - 1.0)
        };
        // Half speed since 30 000: by 45 000 the pace says so (against means that hold some of
        // the slow stretch already, so less than 2).
        assert!(at(45_000).3 > 1.3, "pace at 45 000: {}", at(45_000).3);
        // (Before 60 000 the time left holds a change no model foresees.) 20 000 steps after
        // the machine is free again (a quarter of the run's seconds) and on, the ETA is within
        // 15 % of the time left; the means alone, the slow stretch in them, 37–43 % long.
        for step in [80_000, 85_000, 90_000] {
            let (with, without) = err(step);
            assert!(with.abs() < 0.15, "step {step}: ETA {:+.0} % off", with * 100.0);
            assert!(without > with.abs() + 0.1, "step {step}: the means alone {:+.0} % off", without * 100.0);
        }
        // At constant speed the pace is 1 throughout.
        let steady = simulate(&s, &costs, 1000);
        for (step, eta, left) in steady.iter().filter(|(t, ..)| *t >= 16_000) {
            assert!((eta.unwrap() / left - 1.0).abs() < 1e-6, "step {step}: {eta:?} against {left}");
        }
    }

    #[test]
    fn an_unmeasured_phase_takes_the_other_update_phases_rate_and_spr_the_updates_per_sample_rate() {
        let mut m = EtaModel::new(quick_reed());
        let at = |step| RunPosition { step, rounds_begun: 0, last_round_step: None, rounds_unanswered: 0, task: None };
        assert_eq!(m.remaining_s(&at(0), 256), None, "nothing measured");
        // Seed steps say nothing of an update's cost: no estimate while steps with updates
        // remain; within the seed phase, a SAC run's seed steps alone are estimated.
        m.observe_steps(0, 500, 0.25, false);
        assert_eq!(m.remaining_s(&at(500), 256), None);
        let seed_only = Schedule { seed_steps: 30_000, unsup_end: 30_000, rounds: None, spr: None, ..quick_reed() };
        let mut sac = EtaModel::new(seed_only);
        sac.observe_steps(0, 500, 0.25, false);
        assert!(close(sac.remaining_s(&at(500), 256).unwrap(), 29_500.0 * 0.0005));
        // Unsupervised steps at 8 ms: the learning phase's until its own are measured, and
        // an SPR sample-epoch 8 ms / 256.
        m.observe_steps(500, 1000, 0.25, false);
        m.observe_steps(1000, 2000, 8.0, false);
        let r = m.remaining(&at(2000), 256).unwrap();
        assert!(close(r.steps_s, 28_000.0 * 0.008), "{r:?}");
        let sample_epochs = 0.8 * 20.0 * (5000.0 + 10_000.0 + 15_000.0 + 20_000.0 + 25_000.0);
        assert!(close(r.spr_s, sample_epochs * 0.008 / 256.0), "{r:?}");
        assert_eq!(r.rounds_s, 0.0, "no round measured: its rest counts nothing");
    }

    #[test]
    fn evaluations_in_process_cost_their_env_steps_at_the_seed_rate_until_one_is_measured() {
        let mut m = EtaModel::new(Schedule { rounds: None, spr: None, evaluation_steps: 5000, ..quick_reed() });
        m.observe_steps(0, 1000, 0.5, false);
        m.observe_steps(1000, 2000, 8.0, false);
        let at = |step| RunPosition { step, rounds_begun: 0, last_round_step: None, rounds_unanswered: 0, task: None };
        // Evaluations at 2500, 5000 … 27 500 and the final one: 12, each 5000 × the seed
        // steps' 0.5 ms.
        assert_eq!(m.schedule.evaluations_to_come(2000), 12);
        assert!(close(m.remaining(&at(2000), 256).unwrap().evaluations_s, 12.0 * 2.5));
        m.observe_evaluations(1, 4.0);
        assert!(close(m.remaining(&at(3000), 256).unwrap().evaluations_s, 11.0 * 4.0));
        // The one at a step is still to come at that step; after the last, only the final.
        assert_eq!(m.schedule.evaluations_to_come(2500), 12);
        assert_eq!(m.schedule.evaluations_to_come(2501), 11);
        assert_eq!(m.schedule.evaluations_to_come(29_999), 1);
        assert_eq!(m.schedule.evaluations_to_come(0), 12);
    }

    #[test]
    fn steps_with_no_time_of_their_own_take_the_time_that_came_before_them() {
        // A stretch with no step (the loop idle for its actors) joins the next steps' time.
        let mut m = EtaModel::new(quick_reed());
        m.observe_steps(6000, 6000, 3.0, false);
        m.observe_steps(6000, 7000, 1.0, false);
        let at =
            RunPosition { step: 7000, rounds_begun: 1, last_round_step: Some(5000), rounds_unanswered: 0, task: None };
        assert!(close(m.remaining(&at, 256).unwrap().steps_s, 23_000.0 * 0.004));
    }

    #[test]
    fn an_overdue_round_begins_now_and_later_ones_follow_it() {
        let s = quick_reed();
        // The first round waited (a query out blocks the next): at 12 000 the second is due.
        let at = RunPosition {
            step: 12_000,
            rounds_begun: 1,
            last_round_step: Some(5000),
            rounds_unanswered: 1,
            task: None,
        };
        assert_eq!(s.rounds_to_come(&at), [12_000, 17_000, 22_000, 27_000]);
        let at = RunPosition {
            step: 26_000,
            rounds_begun: 4,
            last_round_step: Some(25_500),
            rounds_unanswered: 0,
            task: None,
        };
        assert!(s.rounds_to_come(&at).is_empty(), "a round at or past the last step never begins");
    }

    #[test]
    fn the_presets_schedules() {
        let of = |preset: &str| {
            let cfg = preset.parse::<reed_common::presets::Preset>().unwrap().config();
            Schedule::of(&cfg, cfg.task, 0)
        };
        let start = RunPosition { step: 0, rounds_begun: 0, last_round_step: None, rounds_unanswered: 0, task: None };
        let tiny = of("tiny/cheetah-run/reed-contrastive/50/oracle");
        assert_eq!(tiny.rounds_to_come(&start), [2000, 2300, 2600, 2900, 3200]);
        assert_eq!(tiny.spr, Some(SprWork { epochs: 1, batch_size: 12, max_steps: None }));
        let quick = of("quick/cheetah-run/reed-contrastive/100/oracle");
        assert_eq!(quick.rounds_to_come(&start), [5000, 10_000, 15_000, 20_000, 25_000]);
        assert_eq!((quick.seed_steps, quick.unsup_end, quick.spr.unwrap().epochs), (1000, 5000, 20));
        assert_eq!(of("quick/cheetah-run/pebble/100/oracle").spr, None);
        assert_eq!(of("quick/cheetah-run/sac").rounds, None);
    }
}
