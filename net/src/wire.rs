//! The messages processes exchange, and their one encoding.
//!
//! Every payload is `b"RD"`, the protocol version (u16, little-endian), then the bincode 2
//! encoding (standard config) of one message. [`decode`] refuses anything else with a
//! [`WireError`] naming what was wrong — a payload over [`MAX_PAYLOAD`], a foreign or
//! truncated header, another version, bytes bincode cannot read, bytes left over, or
//! columns whose lengths disagree with the declared sizes — so a receiver can count and
//! drop it without guessing.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use reed_common::Label;

use crate::PROTOCOL_VERSION;

const MAGIC: [u8; 2] = *b"RD";
/// The largest payload accepted: a policy of 2×1024 units is ~8 MB of f32s; 64 MiB leaves room
/// and still stops a hostile length prefix from allocating the machine away.
pub const MAX_PAYLOAD: usize = 64 << 20;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("payload of {0} bytes is over the {MAX_PAYLOAD}-byte limit")]
    Oversized(usize),
    #[error("payload of {0} bytes is shorter than the 4-byte header")]
    Truncated(usize),
    #[error("not a reed message (magic {0:02x?})")]
    Magic([u8; 2]),
    #[error("protocol version {got}, this build speaks {PROTOCOL_VERSION}")]
    Version { got: u16 },
    #[error("undecodable body: {0}")]
    Body(String),
    #[error("{0} bytes after the message")]
    Trailing(usize),
    #[error("inconsistent message: {0}")]
    Shape(String),
    /// A NaN or infinity, or an action outside [−1, 1]: one such transition in replay turns
    /// the critic and α NaN for the rest of the run.
    #[error("out of range: {0}")]
    Value(String),
    /// Well formed, but not what the run takes from its sender now.
    #[error("refused: {0}")]
    Refused(Refusal),
}

/// Why the learner does not take a well-formed message: it contradicts what the learner knows
/// of its sender or of the run. Each is counted under its own kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("an actor id that is not a key segment")]
    IdNotAKeySegment,
    #[error("a join under the id of a live actor")]
    IdHeld,
    #[error("a message naming another actor than its key")]
    NamesAnotherActor,
    #[error("a batch of an incarnation that never joined, or one replaced since")]
    UnknownIncarnation,
    #[error("a batch whose sizes differ from the task's")]
    Sizes,
    #[error("a PPO batch not of the open round")]
    NotOfOpenRound,
    #[error("a PPO batch without its draws")]
    NoDraws,
    #[error("a batch older than one taken")]
    OlderThanTaken,
    #[error("a batch of an env beyond the actor's")]
    EnvBeyond,
    #[error("an evaluation result for no request of this learner")]
    EvalForNoRequest,
    #[error("an evaluation result that does not answer its request")]
    EvalNotItsRequest,
    #[error("an evaluation result without one finite return per episode")]
    EvalReturns,
}

impl Refusal {
    /// A short stable name for counting drops by kind.
    pub fn kind(self) -> &'static str {
        match self {
            Refusal::IdNotAKeySegment => "refused: id",
            Refusal::IdHeld => "refused: id held",
            Refusal::NamesAnotherActor => "refused: another actor",
            Refusal::UnknownIncarnation => "refused: incarnation",
            Refusal::Sizes => "refused: sizes",
            Refusal::NotOfOpenRound => "refused: round",
            Refusal::NoDraws => "refused: draws",
            Refusal::OlderThanTaken => "refused: old",
            Refusal::EnvBeyond => "refused: env",
            Refusal::EvalForNoRequest => "refused: eval unasked",
            Refusal::EvalNotItsRequest => "refused: eval mismatch",
            Refusal::EvalReturns => "refused: eval returns",
        }
    }
}

impl WireError {
    /// A short stable name for counting drops by kind.
    pub fn kind(&self) -> &'static str {
        match self {
            WireError::Oversized(_) => "oversized",
            WireError::Truncated(_) => "truncated",
            WireError::Magic(_) => "foreign",
            WireError::Version { .. } => "version",
            WireError::Body(_) => "malformed",
            WireError::Trailing(_) => "trailing",
            WireError::Shape(_) => "shape",
            WireError::Value(_) => "value",
            WireError::Refused(r) => r.kind(),
        }
    }
}

/// A message type on the wire; `validate` checks what bincode cannot (column lengths).
pub trait Message: Serialize + DeserializeOwned {
    fn validate(&self) -> Result<(), WireError> {
        Ok(())
    }
}

pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    bincode::serde::encode_into_std_write(msg, &mut out, bincode_config()).expect("writing to a Vec cannot fail");
    out
}

pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, WireError> {
    if bytes.len() > MAX_PAYLOAD {
        return Err(WireError::Oversized(bytes.len()));
    }
    if bytes.len() < 4 {
        return Err(WireError::Truncated(bytes.len()));
    }
    if bytes[..2] != MAGIC {
        return Err(WireError::Magic([bytes[0], bytes[1]]));
    }
    let got = u16::from_le_bytes([bytes[2], bytes[3]]);
    if got != PROTOCOL_VERSION {
        return Err(WireError::Version { got });
    }
    let (msg, used): (M, usize) =
        bincode::serde::decode_from_slice(&bytes[4..], bincode_config()).map_err(|e| WireError::Body(e.to_string()))?;
    if used != bytes.len() - 4 {
        return Err(WireError::Trailing(bytes.len() - 4 - used));
    }
    msg.validate()?;
    Ok(msg)
}

fn bincode_config() -> impl bincode::config::Config {
    // The limit keeps a corrupt length prefix from asking for gigabytes.
    bincode::config::standard().with_limit::<MAX_PAYLOAD>()
}

fn check_len(what: &str, got: usize, want: usize) -> Result<(), WireError> {
    if got == want { Ok(()) } else { Err(WireError::Shape(format!("{what}: {got} values, expected {want}"))) }
}

/// An actor joining (or re-joining) a run: who it is and what its envs look like. The learner
/// answers with pacing credits; a mismatch with the run's task is refused by the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Join {
    pub actor: String,
    /// Random per actor process: a restarted actor is a new incarnation of the same id.
    pub incarnation: u64,
    /// The task's identity (`reed_envs::TaskInfo::identity`): a built-in task's name, or a
    /// task file's name and digest.
    pub task: String,
    pub obs_dim: u32,
    pub act_dim: u32,
    pub qpos_dim: u32,
    /// Environments it steps (a PPO round asks each for `envs × rollout` steps).
    pub envs: u32,
    /// Steps it asks to run ahead of the learner (its envs × batch × 2 covers what it buffers).
    pub window: u64,
    /// Steps it has sent so far and the seq of its next batch (non-zero when it re-joins a
    /// restarted learner).
    pub sent: u64,
    pub next_seq: u64,
}
/// Envs one actor may step (each becomes a replay stream on the learner).
pub const MAX_ENVS: u32 = 4096;

impl Message for Join {
    fn validate(&self) -> Result<(), WireError> {
        if !(1..=MAX_ENVS).contains(&self.envs) {
            return Err(WireError::Value(format!("{} envs (1 to {MAX_ENVS})", self.envs)));
        }
        Ok(())
    }
}

/// Consecutive environment steps of one actor, column by column (row-major `n × dim`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionBatch {
    pub actor: String,
    pub incarnation: u64,
    /// The batch's position in this incarnation's stream (0, 1, …): the learner detects gaps.
    pub seq: u64,
    /// Which of the actor's envs the steps come from (their episodes are consecutive).
    pub env: u32,
    /// The policy the actions came from (0: uniform random, before the first policy).
    pub policy_version: u64,
    pub obs_dim: u32,
    pub act_dim: u32,
    pub qpos_dim: u32,
    pub obs: Vec<f32>,
    /// The action the env was given (clipped or squashed into its bounds).
    pub action: Vec<f32>,
    /// PPO: the policy's Gaussian draw before clipping, whose log-probability PPO's ratio
    /// needs (`n × act_dim`); empty for SAC.
    pub sample: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminal: Vec<bool>,
    /// The step ended its episode (time limit or terminal).
    pub episode_end: Vec<bool>,
    /// Physics positions at `obs`, for rendering segments to a human.
    pub qpos: Vec<f32>,
}

impl TransitionBatch {
    pub fn len(&self) -> usize {
        self.reward.len()
    }
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// The first value outside a task's bounds (`reed_envs::TaskName::bounds`: what its
    /// physics can produce), naming it; `None` when every value is inside. Finite but huge
    /// values (1e30) pass [`Message::validate`] and would turn a learner's losses NaN.
    pub fn outside_bounds(&self, obs_abs: f32, qpos_abs: f32, reward: (f32, f32)) -> Option<String> {
        let columns: [(&str, &[f32], f32); 4] = [
            ("obs", &self.obs, obs_abs),
            ("next_obs", &self.next_obs, obs_abs),
            ("qpos", &self.qpos, qpos_abs),
            ("sample", &self.sample, MAX_DRAW),
        ];
        for (what, v, bound) in columns {
            if let Some(i) = v.iter().position(|x| x.abs() > bound) {
                return Some(format!("{what}[{i}] is {:e}, beyond the task's ±{bound:e}", v[i]));
            }
        }
        let (lo, hi) = reward;
        self.reward
            .iter()
            .position(|r| !(lo..=hi).contains(r))
            .map(|i| format!("reward[{i}] is {:e}, outside the task's [{lo}, {hi}]", self.reward[i]))
    }
}

impl Message for TransitionBatch {
    fn validate(&self) -> Result<(), WireError> {
        let n = self.reward.len();
        let (o, a, q) = (self.obs_dim as usize, self.act_dim as usize, self.qpos_dim as usize);
        check_len("obs", self.obs.len(), n * o)?;
        check_len("next_obs", self.next_obs.len(), n * o)?;
        check_len("action", self.action.len(), n * a)?;
        if !self.sample.is_empty() {
            check_len("sample", self.sample.len(), n * a)?;
        }
        check_len("qpos", self.qpos.len(), n * q)?;
        check_len("terminal", self.terminal.len(), n)?;
        check_len("episode_end", self.episode_end.len(), n)?;
        let columns: [(&str, &[f32]); 6] = [
            ("obs", &self.obs),
            ("next_obs", &self.next_obs),
            ("action", &self.action),
            ("sample", &self.sample),
            ("qpos", &self.qpos),
            ("reward", &self.reward),
        ];
        for (what, v) in columns {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(WireError::Value(format!("{what}[{i}] is {}", v[i])));
            }
        }
        // (Actors clip or squash every action into the env's [−1, 1]; PPO's draws are not.)
        if let Some(i) = self.action.iter().position(|a| a.abs() > 1.0) {
            return Err(WireError::Value(format!("action[{i}] is {}, outside [-1, 1]", self.action[i])));
        }
        Ok(())
    }
}

/// The largest PPO draw (before clipping) a batch may hold: a Gaussian around a bounded
/// action with a clamped log-std stays within a few units; 1e30 makes the policy ratio, and
/// with it the run, non-finite.
pub const MAX_DRAW: f32 = 1e3;

/// Pacing: the total number of steps `actor`'s incarnation may have sent so far. Cumulative,
/// so a lost or repeated message changes nothing. `u64::MAX`: unpaced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pace {
    pub actor: String,
    pub incarnation: u64,
    pub granted: u64,
    /// The granted steps must act with this policy version or a newer one (a PPO round's
    /// policy); 0: whatever policy the actor has.
    pub policy_version: u64,
    /// The run is over: stop.
    pub finished: bool,
    /// The learner will not take this actor (another task or sizes): why, naming the field.
    pub refused: Option<String>,
}
impl Message for Pace {}

impl Pace {
    /// `actor`'s incarnation may have sent `granted` steps in all, acting with
    /// `policy_version` or newer (0: any).
    pub fn grant(actor: &str, incarnation: u64, granted: u64, policy_version: u64) -> Pace {
        Pace { actor: actor.to_string(), incarnation, granted, policy_version, finished: false, refused: None }
    }

    /// The run is over after the `granted` steps taken: `actor` stops.
    pub fn finish(actor: &str, incarnation: u64, granted: u64) -> Pace {
        Pace { finished: true, ..Pace::grant(actor, incarnation, granted, 0) }
    }

    /// The learner will not take `actor`'s incarnation, and says why: it stops.
    pub fn refusal(actor: &str, incarnation: u64, why: String) -> Pace {
        Pace { refused: Some(why), ..Pace::finish(actor, incarnation, 0) }
    }
}

/// The learner's newest policy: the actor network as safetensors bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyUpdate {
    pub version: u64,
    /// Learner steps when it was taken.
    pub step: u64,
    pub weights: Vec<u8>,
}
impl Message for PolicyUpdate {}

/// What a run is, as its learner answers on `run` (an actor started without `--task` asks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub task: String,
    pub obs_dim: u32,
    pub act_dim: u32,
    pub qpos_dim: u32,
}
impl Message for RunInfo {}

/// Asks one actor for `episodes` deterministic evaluation episodes with a given policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRequest {
    pub id: u64,
    pub actor: String,
    pub step: u64,
    pub episodes: u32,
    pub policy: PolicyUpdate,
}
impl Message for EvalRequest {}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub id: u64,
    pub actor: String,
    pub step: u64,
    pub policy_version: u64,
    /// True-reward return of each episode.
    pub returns: Vec<f64>,
    /// Whether each episode met the task's success condition at some step (Meta-World);
    /// empty for tasks without one.
    pub successes: Vec<bool>,
}
impl Message for EvalResult {
    fn validate(&self) -> Result<(), WireError> {
        if let Some(r) = self.returns.iter().find(|r| !r.is_finite()) {
            return Err(WireError::Value(format!("an episode return of {r}")));
        }
        Ok(())
    }
}

/// One segment of a query pair: what a scripted teacher needs (per-step true rewards) and
/// what a human needs (the physics positions to render).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuerySegment {
    pub rewards: Vec<f32>,
    /// `rewards.len() × qpos_dim`, row-major.
    pub qpos: Vec<f32>,
}

/// A feedback round's pairs. Idempotent by `id`: the learner may send it again (timeout,
/// teacher restart) and uses the first answer only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeacherQuery {
    pub id: u64,
    pub task: String,
    /// The feedback round (0 first): B-Pref's thresholds depend on it.
    pub round: u32,
    /// B-Pref's teacher margin (mean recent episode return scaled to a segment).
    pub margin: f64,
    pub qpos_dim: u32,
    /// Labels asked for in the run's earlier rounds, and the run's whole budget (a person
    /// labelling wants to see how far along they are).
    pub asked_before: u32,
    pub budget: u32,
    pub pairs: Vec<(QuerySegment, QuerySegment)>,
}

impl Message for TeacherQuery {
    fn validate(&self) -> Result<(), WireError> {
        if !self.margin.is_finite() {
            return Err(WireError::Value(format!("margin is {}", self.margin)));
        }
        for (i, (a, b)) in self.pairs.iter().enumerate() {
            for (which, s) in [("first", a), ("second", b)] {
                if let Some(x) = s.rewards.iter().chain(&s.qpos).find(|x| !x.is_finite()) {
                    return Err(WireError::Value(format!("pair {i} {which} segment holds {x}")));
                }
            }
        }
        for (i, (a, b)) in self.pairs.iter().enumerate() {
            for (which, s) in [("first", a), ("second", b)] {
                check_len(
                    &format!("pair {i} {which} segment qpos"),
                    s.qpos.len(),
                    s.rewards.len() * self.qpos_dim as usize,
                )?;
            }
        }
        Ok(())
    }
}

/// One label per pair of query `id`, in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeacherAnswer {
    pub id: u64,
    pub teacher: String,
    pub labels: Vec<Label>,
}
impl Message for TeacherAnswer {
    fn validate(&self) -> Result<(), WireError> {
        // The name goes into the learner's log and every label's line of labels.log: a
        // newline there would forge a line of its own.
        let n = self.teacher.chars().count();
        if !(1..=MAX_TEACHER_NAME).contains(&n) || self.teacher.chars().any(char::is_control) {
            return Err(WireError::Value(format!(
                "a teacher name of {n} characters{}: 1-{MAX_TEACHER_NAME}, no control characters",
                if self.teacher.chars().any(char::is_control) { " with control characters" } else { "" }
            )));
        }
        Ok(())
    }
}

/// The longest teacher name taken (`human:` and its labellers' ids, or a script's name).
pub const MAX_TEACHER_NAME: usize = 256;

#[cfg(test)]
mod tests {
    use super::*;

    fn batch() -> TransitionBatch {
        TransitionBatch {
            actor: "a0".into(),
            incarnation: 7,
            seq: 3,
            env: 0,
            policy_version: 2,
            obs_dim: 2,
            act_dim: 1,
            qpos_dim: 1,
            obs: vec![1.0, 2.0, 3.0, 4.0],
            action: vec![0.5, -0.5],
            sample: vec![],
            next_obs: vec![3.0, 4.0, 5.0, 6.0],
            reward: vec![0.1, 0.2],
            terminal: vec![false, false],
            episode_end: vec![false, true],
            qpos: vec![0.0, 1.0],
        }
    }

    #[test]
    fn a_teacher_name_that_could_forge_a_log_line_is_refused() {
        let answer = |teacher: &str| TeacherAnswer { id: 0, teacher: teacher.into(), labels: vec![] };
        assert!(decode::<TeacherAnswer>(&encode(&answer("human:ann,bob"))).is_ok());
        for bad in ["", "m\n2030-01-01T00:00:00Z INFO forged", "m\r", "\u{1b}[31m", &"x".repeat(MAX_TEACHER_NAME + 1)] {
            let e = decode::<TeacherAnswer>(&encode(&answer(bad))).unwrap_err();
            assert!(matches!(e, WireError::Value(_)), "{bad:?}: {e}");
        }
    }

    #[test]
    fn round_trips() {
        let b = batch();
        assert_eq!(decode::<TransitionBatch>(&encode(&b)).unwrap(), b);
        let q = TeacherAnswer { id: 9, teacher: "oracle".into(), labels: vec![Label::Equal, Label::Skip] };
        assert_eq!(decode::<TeacherAnswer>(&encode(&q)).unwrap(), q);
    }

    #[test]
    fn every_way_of_being_wrong_is_named() {
        let good = encode(&batch());
        assert_eq!(decode::<TransitionBatch>(&good[..3]).unwrap_err().kind(), "truncated");
        assert_eq!(decode::<TransitionBatch>(b"XXXXXXXX").unwrap_err().kind(), "foreign");
        let mut v = good.clone();
        v[2] = 99;
        assert_eq!(decode::<TransitionBatch>(&v).unwrap_err(), WireError::Version { got: 99 });
        assert_eq!(decode::<TransitionBatch>(&good[..good.len() - 5]).unwrap_err().kind(), "malformed");
        let mut v = good.clone();
        v.push(0);
        assert_eq!(decode::<TransitionBatch>(&v).unwrap_err(), WireError::Trailing(1));
        let mut b = batch();
        b.qpos.pop();
        let err = decode::<TransitionBatch>(&encode(&b)).unwrap_err();
        assert_eq!(err, WireError::Shape("qpos: 1 values, expected 2".into()));
        let mut b = batch();
        b.sample = vec![0.6];
        let err = decode::<TransitionBatch>(&encode(&b)).unwrap_err();
        assert_eq!(err, WireError::Shape("sample: 1 values, expected 2".into()));
        b.sample = vec![0.6, -1.7];
        assert!(decode::<TransitionBatch>(&encode(&b)).is_ok(), "a PPO batch carries its draws");
        for (column, bad) in [("obs", f32::NAN), ("next_obs", f32::INFINITY), ("reward", f32::NEG_INFINITY)] {
            let mut b = batch();
            match column {
                "obs" => b.obs[3] = bad,
                "next_obs" => b.next_obs[0] = bad,
                _ => b.reward[1] = bad,
            }
            let err = decode::<TransitionBatch>(&encode(&b)).unwrap_err();
            assert_eq!(err.kind(), "value", "{column}: {err}");
            assert!(err.to_string().contains(column), "{err}");
        }
        let mut b = batch();
        b.action[1] = -1.5;
        assert_eq!(decode::<TransitionBatch>(&encode(&b)).unwrap_err().kind(), "value");
        b.action[1] = -1.0;
        b.sample = vec![f32::NAN, 0.0];
        assert_eq!(decode::<TransitionBatch>(&encode(&b)).unwrap_err().kind(), "value");
        assert_eq!(decode::<TransitionBatch>(&vec![0u8; MAX_PAYLOAD + 1]).unwrap_err().kind(), "oversized");
        // A message of another type is not silently accepted as this one.
        let pace = encode(&Pace {
            actor: "a0".into(),
            incarnation: 1,
            granted: 5,
            policy_version: 0,
            finished: false,
            refused: None,
        });
        assert!(decode::<TransitionBatch>(&pace).is_err());
    }

    #[test]
    fn a_huge_length_prefix_does_not_allocate() {
        // A header, then a Vec length of u64::MAX in bincode's varint form.
        let mut v = encode(&Pace {
            actor: String::new(),
            incarnation: 0,
            granted: 0,
            policy_version: 0,
            finished: false,
            refused: None,
        })[..4]
            .to_vec();
        v.extend_from_slice(&[0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff]);
        assert_eq!(decode::<TransitionBatch>(&v).unwrap_err().kind(), "malformed");
    }
}
