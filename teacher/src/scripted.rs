//! B-Pref's scripted teachers, rule for rule.
//!
//! For a pair with per-step true rewards r¹, r² (length H) and R_i = Σ_t r^i_t, B-Pref's
//! `get_label` does, in this order:
//! 1. skip: drop the pair if max(R1, R2) ≤ thres_skip (only when thres_skip > 0);
//! 2. equal: remember whether |R1 − R2| < thres_equal (on the undiscounted sums);
//! 3. myopia: S_i = Σ_t γ^(H−1−t) r^i_t (γ = 1 but for the myopic teacher);
//! 4. label: rational 1·(S1 < S2), or with β > 0 a Bernoulli(softmax(β·[S1, S2])₂) draw;
//! 5. mistake: flip with probability ε (B-Pref: `rand() <= eps_mistake`);
//! 6. equal pairs are labelled Equal.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reed_common::{Label, TeacherKind};

/// B-Pref's parameters for each teacher (its `teacher_*` settings).
pub trait BPrefParams {
    fn params(self) -> TeacherParams;
}

impl BPrefParams for TeacherKind {
    fn params(self) -> TeacherParams {
        let oracle = TeacherParams { beta: None, gamma: 1.0, eps_mistake: 0.0, eps_skip: 0.0, eps_equal: 0.0 };
        match self {
            TeacherKind::Oracle => oracle,
            TeacherKind::Mistake => TeacherParams { eps_mistake: 0.1, ..oracle },
            TeacherKind::Noisy => TeacherParams { beta: Some(1.0), ..oracle },
            TeacherKind::Skip => TeacherParams { eps_skip: 0.1, ..oracle },
            TeacherKind::Myopic => TeacherParams { gamma: 0.9, ..oracle },
            TeacherKind::Equal => TeacherParams { eps_equal: 0.1, ..oracle },
        }
    }
}

/// B-Pref's `teacher_beta` (None for its −1: rational), `teacher_gamma`, `teacher_eps_mistake`,
/// `teacher_eps_skip`, `teacher_eps_equal`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherParams {
    pub beta: Option<f64>,
    pub gamma: f64,
    pub eps_mistake: f64,
    pub eps_skip: f64,
    pub eps_equal: f64,
}

/// The absolute skip and equal thresholds in effect for a round.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Thresholds {
    pub skip: f64,
    pub equal: f64,
}

impl Thresholds {
    /// thres = ε · margin, with margin = mean of the last training-episode true returns ×
    /// segment length / episode length. B-Pref's own training loop passes ε·margin to a setter
    /// that multiplies by ε again from the second round on (ε²·margin); `bpref_eps_squared`
    /// reproduces that, off by default.
    pub fn from_margin(params: &TeacherParams, margin: f64, round: usize, bpref_eps_squared: bool) -> Thresholds {
        let scale = |eps: f64| if bpref_eps_squared && round > 0 { eps * eps } else { eps };
        Thresholds { skip: scale(params.eps_skip) * margin, equal: scale(params.eps_equal) * margin }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TeacherError {
    #[error(transparent)]
    UnknownKind(#[from] reed_common::UnknownTeacher),
    #[error("pair {pair}: segments have {len1} and {len2} steps; both must have the same, non-zero length")]
    SegmentLength { pair: usize, len1: usize, len2: usize },
    #[error("pair {pair}: reward {value} is not a finite number")]
    NotFinite { pair: usize, value: f64 },
    #[error(
        "{0} has no [reward]: a scripted teacher labels by the task's reward, and its steps' rewards \
         are 0. Label it in the browser (`reed-teacher serve --human`, or `deploy/run_local.sh --human`), \
         or give its task file a [reward]"
    )]
    NoReward(reed_envs::TaskName),
    /// The task could not be read (a task file's error, kept as its message).
    #[error("{0}")]
    Task(String),
}

impl ScriptedTeacher {
    /// Refuses a task a scripted teacher cannot label: a task file without a `[reward]`.
    pub fn can_label(task: reed_envs::TaskName) -> Result<(), TeacherError> {
        let info = reed_envs::TaskInfo::of(task).map_err(|e| TeacherError::Task(e.to_string()))?;
        if !info.has_reward {
            return Err(TeacherError::NoReward(task));
        }
        Ok(())
    }
}

/// A seeded B-Pref teacher.
#[derive(Debug, Clone)]
pub struct ScriptedTeacher {
    params: TeacherParams,
    thresholds: Thresholds,
    rng: ChaCha8Rng,
}

impl ScriptedTeacher {
    pub fn new(kind: TeacherKind, seed: u64) -> ScriptedTeacher {
        ScriptedTeacher::with_params(kind.params(), seed)
    }

    pub fn with_params(params: TeacherParams, seed: u64) -> ScriptedTeacher {
        ScriptedTeacher { params, thresholds: Thresholds::default(), rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    pub fn params(&self) -> &TeacherParams {
        &self.params
    }

    pub fn set_thresholds(&mut self, t: Thresholds) {
        self.thresholds = t;
    }

    pub fn thresholds(&self) -> Thresholds {
        self.thresholds
    }

    /// Answers a learner's query: thresholds from its margin and round (B-Pref's rule), then
    /// one label per pair. The single-process driver and the teacher service both call this.
    pub fn answer(
        &mut self,
        q: &reed_net::wire::TeacherQuery,
        bpref_eps_squared: bool,
    ) -> Result<Vec<Label>, TeacherError> {
        self.thresholds = Thresholds::from_margin(&self.params, q.margin, q.round as usize, bpref_eps_squared);
        let r = |s: &reed_net::wire::QuerySegment| s.rewards.iter().map(|&x| x as f64).collect::<Vec<f64>>();
        q.pairs.iter().enumerate().map(|(i, (a, b))| self.label(i, &r(a), &r(b))).collect()
    }

    /// One label per pair `(r1, r2)` of per-step true rewards.
    pub fn label_all(&mut self, pairs: &[(Vec<f64>, Vec<f64>)]) -> Result<Vec<Label>, TeacherError> {
        pairs.iter().enumerate().map(|(i, (a, b))| self.label(i, a, b)).collect()
    }

    /// The label of one pair (`pair` is its index, for error messages).
    pub fn label(&mut self, pair: usize, r1: &[f64], r2: &[f64]) -> Result<Label, TeacherError> {
        if r1.is_empty() || r1.len() != r2.len() {
            return Err(TeacherError::SegmentLength { pair, len1: r1.len(), len2: r2.len() });
        }
        if let Some(&value) = r1.iter().chain(r2).find(|v| !v.is_finite()) {
            return Err(TeacherError::NotFinite { pair, value });
        }
        let p = self.params;
        let (sum1, sum2): (f64, f64) = (r1.iter().sum(), r2.iter().sum());
        if self.thresholds.skip > 0.0 && sum1.max(sum2) <= self.thresholds.skip {
            return Ok(Label::Skip);
        }
        let equal = (sum1 - sum2).abs() < self.thresholds.equal;

        let h = r1.len();
        let discounted =
            |r: &[f64]| -> f64 { r.iter().enumerate().map(|(t, x)| p.gamma.powi((h - 1 - t) as i32) * x).sum() };
        let (s1, s2) = (discounted(r1), discounted(r2));
        let mut label = match p.beta {
            Some(beta) if beta > 0.0 => {
                // softmax(β·[S1, S2])₂ = 1 / (1 + exp(β·(S1 − S2))).
                let p_second = 1.0 / (1.0 + (beta * (s1 - s2)).exp());
                if self.rng.random::<f64>() < p_second { Label::PreferSecond } else { Label::PreferFirst }
            }
            _ => {
                if s1 < s2 {
                    Label::PreferSecond
                } else {
                    Label::PreferFirst
                }
            }
        };
        // B-Pref draws a mistake number for every label, whether or not ε > 0.
        if self.rng.random::<f64>() <= p.eps_mistake && p.eps_mistake > 0.0 {
            label = label.flipped();
        }
        Ok(if equal { Label::Equal } else { label })
    }
}
