//! A run directory's files and the two logs in it, each with one schema: `metrics.jsonl`
//! ([`MetricsLine`], one JSON object per line, tagged by `"kind"`) and `labels.log`
//! ([`LabelLine`], one JSON object per label). The learner writes them through these types;
//! the report, the plots, resume and the tests read them back through the same types.
//! `docs/run-logs.md` documents every field.
//!
//! Compatibility: a field added later is an `Option` (older lines lack it and read as `None`);
//! a field a reader does not know is ignored, and a line of a kind it does not know reads as
//! [`MetricsLine::Other`], so the directories of every earlier version still read. A float
//! that was not finite (a loss before the first update) is written as `null` (JSON has no
//! NaN) and reads back as NaN.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Deserializer, Serialize};

use crate::Label;

/// The files of a run directory (`runs/NAME/`).
pub mod files {
    /// The resolved config the run was made with.
    pub const CONFIG: &str = "config.toml";
    /// [`super::MetricsLine`]s.
    pub const METRICS: &str = "metrics.jsonl";
    /// [`super::LabelLine`]s, each on disk (fsync'd) before the label is used.
    pub const LABELS: &str = "labels.log";
    /// The final policy (what actors act with), written when the run ends: its presence
    /// marks a finished run.
    pub const ACTOR_WEIGHTS: &str = "actor.safetensors";
    /// The final reward ensemble (PEBBLE/REED runs), for `reward = "model"` runs.
    pub const REWARD_MODEL: &str = "reward_model.pt";
    /// The run's learning curve, drawn from [`METRICS`] when it ends.
    pub const CURVE_SVG: &str = "curve.svg";
    /// The latest whole checkpoint, and the one before it.
    pub const CHECKPOINT: &str = "checkpoint";
    pub const CHECKPOINT_OLD: &str = "checkpoint.old";
    /// The directory's [`crate::run_lock::RunLock`]: the holder's pid.
    pub const LOCK: &str = "lock";
    /// A task-file run's task as it began: copies of the spec and its model, and
    /// [`TASK_IDENTITY`] (a resume on an edited task file is refused by it).
    pub const TASK_COPY: &str = "task";
    /// In [`TASK_COPY`]: the task's identity (`reed_envs::TaskInfo::identity`), one line.
    pub const TASK_IDENTITY: &str = "identity";
    /// [`super::EtaRecord`]: the run's estimate of the time it has left, as its progress line
    /// last printed it (rewritten whole at each line).
    pub const ETA: &str = "eta.json";
}

/// What a run's driver estimated it had left at its last progress line (`reed_learner::eta`'s
/// model), for `reed-exp status` to read of a run in flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EtaRecord {
    pub step: u64,
    pub total_steps: u64,
    /// Seconds left as of `written_unix_s`.
    pub remaining_s: f64,
    /// The model's pace: > 1 when the run has gone slower of late than its means.
    pub pace: f64,
    /// When it was written, in seconds since the Unix epoch.
    pub written_unix_s: f64,
}

impl EtaRecord {
    /// Writes `dir/eta.json` whole (a temporary file renamed over it: a reader never sees half).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let tmp = dir.join(".eta.json.tmp");
        std::fs::write(&tmp, serde_json::to_string(self).expect("an ETA record serialises"))?;
        std::fs::rename(tmp, dir.join(files::ETA))
    }

    /// `dir/eta.json`, if there is one that reads as a record with finite, non-negative
    /// values and a step within the run; anything else is no record (the file is a hint, not
    /// a result: a status shows its own estimate without it).
    pub fn read(dir: &Path) -> Option<EtaRecord> {
        let r: EtaRecord = serde_json::from_str(&std::fs::read_to_string(dir.join(files::ETA)).ok()?).ok()?;
        let fine = |v: f64| v.is_finite() && v >= 0.0;
        (fine(r.remaining_s) && fine(r.pace) && fine(r.written_unix_s) && r.step <= r.total_steps).then_some(r)
    }

    /// Now, in seconds since the Unix epoch: what `written_unix_s` and
    /// [`EtaRecord::remaining_at`] count in.
    pub fn now_unix_s() -> f64 {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
    }

    /// Seconds left at `now_unix_s`: the record's, less the time since it was written.
    pub fn remaining_at(&self, now_unix_s: f64) -> f64 {
        (self.remaining_s - (now_unix_s - self.written_unix_s).max(0.0)).max(0.0)
    }
}

/// Reads a JSON `null` as NaN: how a non-finite float written by serde_json comes back.
fn null_as_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// What a PPO update's advantages were computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PpoRewardSource {
    /// The environment's reward (the PPO baseline).
    True,
    /// The reward ensemble's prediction (after the first feedback round).
    Predicted,
    /// State entropy, before the first round (PrefPPO's unsupervised phase).
    StateEntropy,
}

/// What one actor id sent over a distributed run (all its incarnations).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActorTally {
    pub batches: u64,
    pub steps: u64,
    /// Batches that never came: gaps in an incarnation's sequence numbers.
    pub missing: u64,
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MetricsLine {
    /// The first line of a run: the commit of the code that made it.
    Start { commit: String, name: String, device: Option<String> },
    /// The first line after a resume: the commit of the code that went on with the run.
    ResumeBuild { commit: String, name: String, device: Option<String> },
    /// A resume: the step it went on from and how many labels the checkpoint held.
    Resume {
        step: u64,
        labels: Option<usize>,
        /// Labels of the open query found in `labels.log` and used without asking again.
        labels_from_log: usize,
        checkpoint: Option<String>,
    },
    /// A training episode ended.
    TrainEpisode {
        step: u64,
        episode: u64,
        /// The environment's (true) return.
        episode_return: f64,
        /// The reward model's return for the episode (only one it scored from start to end).
        episode_predicted_return: Option<f64>,
        steps_per_s: f64,
        #[serde(deserialize_with = "null_as_nan")]
        critic_loss: f64,
        #[serde(deserialize_with = "null_as_nan")]
        alpha: f64,
        actor_loss: Option<f64>,
        entropy: Option<f64>,
        /// Labels used so far (`None` without feedback).
        labels: Option<usize>,
        wall_s: f64,
    },
    /// An evaluation (mean over its episodes).
    Eval {
        step: u64,
        eval_return: f64,
        /// Meta-World: the share of episodes that met the task's success criterion.
        success_rate: Option<f64>,
        wall_s: f64,
    },
    /// A feedback round's query went out (after REED's SPR training, when REED is on).
    Query {
        step: u64,
        query: u64,
        pairs: usize,
        /// The scripted teacher's margin (B-Pref's thresholds scale with it).
        margin: f64,
        reed_steps: Option<usize>,
        reed_loss_first: Option<f64>,
        reed_loss_last: Option<f64>,
        reed_loss_valid: Option<f64>,
        reed_ms: Option<f64>,
        /// The std of the normalised SPR projections across a held-out batch: about 1 when
        /// spread out, 0 when collapsed.
        reed_projection_spread: Option<f64>,
        /// REED's task trained beside SAC (`device.threads ≥ 2`): how long the round waited
        /// for it, the step it began at (it saw the transitions stored then), and of
        /// `reed_steps` those of the top-up in line over the transitions stored since.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reed_waited_ms: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reed_snapshot_step: Option<u64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reed_topup_steps: Option<usize>,
    },
    /// A feedback round's labels were used: the reward ensemble trained on them.
    FeedbackRound {
        step: u64,
        query_step: u64,
        round: u64,
        /// Which teacher answered (`oracle`, `human:tab-a,tab-b`, …).
        teacher: Option<String>,
        asked: usize,
        labelled: usize,
        labels_total: usize,
        dataset: usize,
        reward_epochs: usize,
        #[serde(deserialize_with = "null_as_nan")]
        reward_train_accuracy: f64,
        #[serde(deserialize_with = "null_as_nan")]
        reward_loss: f64,
        heldout_accuracy: Option<f64>,
        heldout_pairs: usize,
        /// Pearson correlation of predicted and true reward over the replay buffer.
        reward_true_corr: Option<f64>,
        reward_update_mean_sq: Option<f64>,
        reward_update_relative: Option<f64>,
    },
    /// One PPO update over a rollout.
    PpoUpdate {
        step: u64,
        update: u64,
        samples: usize,
        streams: usize,
        reward: PpoRewardSource,
        epochs: usize,
        minibatches: usize,
        #[serde(deserialize_with = "null_as_nan")]
        policy_loss: f64,
        #[serde(deserialize_with = "null_as_nan")]
        value_loss: f64,
        #[serde(deserialize_with = "null_as_nan")]
        entropy: f64,
        #[serde(deserialize_with = "null_as_nan")]
        approx_kl: f64,
        #[serde(deserialize_with = "null_as_nan")]
        clip_fraction: f64,
        #[serde(deserialize_with = "null_as_nan")]
        explained_variance: f64,
        #[serde(deserialize_with = "null_as_nan")]
        mean_reward: f64,
        update_ms: f64,
    },
    /// Where the run's time went, by phase (seconds), written when it ends.
    Profile { wall_s: f64, phase_s: BTreeMap<String, f64> },
    /// A distributed run's end (`reed-learner serve`).
    Summary {
        step: u64,
        wall_s: f64,
        labels: usize,
        queries_sent: u64,
        answers_ignored: u64,
        /// Messages dropped as malformed or unexpected, all keys together.
        dropped: u64,
        transport_s: f64,
        batches: u64,
        bytes_in: u64,
        rounds: u64,
        short_rounds: u64,
        waited_for_labels_s: f64,
        #[serde(default)]
        actors: BTreeMap<String, ActorTally>,
        /// The labels the config asked for (`pebble.max_feedback`; 0 for a true-reward run).
        #[serde(default)]
        label_budget: Option<usize>,
        /// Whether the run learned from the preferences it asked for ([`Preferences::of`]).
        #[serde(default)]
        preferences: Option<Preferences>,
    },
    /// A kind this version does not know (written by a later one): skipped by readers.
    #[serde(other)]
    Other,
}

/// How a run's preferences went, decided once when it ends. A run that was to learn its
/// reward from preferences and used none has learned nothing a person or teacher said: its
/// policy chases an untrained reward model, and `reed-learner serve` exits 3 on it
/// ([`Preferences::is_failure`]) so that no script takes it for a result (docs/teachers.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preferences {
    /// The run trains on the true reward: no preferences were asked for.
    #[default]
    NotAsked,
    /// Every label of the budget was used.
    Complete,
    /// Some labels were used, fewer than the budget (a run stopped early, a teacher that
    /// skipped or whose answers were refused or late).
    Short,
    /// Labels were asked for and none was used.
    None,
}

impl Preferences {
    pub fn of(learned_reward: bool, used: usize, budget: usize) -> Preferences {
        match (learned_reward, used) {
            (false, _) => Preferences::NotAsked,
            (true, 0) if budget > 0 => Preferences::None,
            (true, u) if u < budget => Preferences::Short,
            (true, _) => Preferences::Complete,
        }
    }

    /// A preference run that learned from no preferences.
    pub fn is_failure(self) -> bool {
        self == Preferences::None
    }
}

impl MetricsLine {
    /// The line as written: one JSON object, no newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a metrics line serialises")
    }
}

/// One line of `labels.log`: a label the learner used, with where its pair came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelLine {
    /// The query (feedback round) id.
    pub query: u64,
    /// The step the query went out at.
    pub step: u64,
    /// The pair's index in the query.
    pub pair: usize,
    /// Each segment's (episode, first step in it).
    pub episodes: [u64; 2],
    pub starts: [usize; 2],
    /// `PreferFirst`, `PreferSecond`, `Equal` or `Skip`.
    pub label: Label,
    pub teacher: Option<String>,
}

impl LabelLine {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a label line serialises")
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    #[error("reading {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: not a {what} line: {reason}")]
    Parse { path: PathBuf, line: usize, what: &'static str, reason: String },
}

/// Every line of a `metrics.jsonl`, in order; a line that is not one is an error naming it.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>, RunLogError> {
    let text = std::fs::read_to_string(path).map_err(|source| RunLogError::Read { path: path.into(), source })?;
    parse_metrics(&text).map_err(|(line, reason)| RunLogError::Parse {
        path: path.into(),
        line,
        what: "metrics",
        reason,
    })
}

/// [`read_metrics`] on text: `Err((line number, why))` for the first line that is not one.
pub fn parse_metrics(text: &str) -> Result<Vec<MetricsLine>, (usize, String)> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| (i + 1, e.to_string())))
        .collect()
}

/// The lines of a `labels.log` that parse, each with its line number; the others (a byte
/// corrupted on disk) are returned apart, so a caller can ask those labels again rather than
/// trust them.
pub fn parse_labels(text: &str) -> (Vec<LabelLine>, Vec<usize>) {
    let (mut good, mut bad) = (Vec::new(), Vec::new());
    for (i, l) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        match serde_json::from_str(l) {
            Ok(line) => good.push(line),
            Err(_) => bad.push(i + 1),
        }
    }
    (good, bad)
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_eta_record_reads_back_and_a_hostile_one_is_none() {
        let dir = std::env::temp_dir().join(format!("reed-eta-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let r = super::EtaRecord { step: 500, total_steps: 1000, remaining_s: 90.0, pace: 1.2, written_unix_s: 1e9 };
        r.write(&dir).unwrap();
        assert_eq!(super::EtaRecord::read(&dir), Some(r));
        assert_eq!(r.remaining_at(1e9 + 30.0), 60.0);
        assert_eq!(r.remaining_at(1e9 + 300.0), 0.0);
        for bad in [
            r#"{"step":500,"total_steps":1000,"remaining_s":-1,"pace":1,"written_unix_s":1}"#,
            r#"{"step":5000,"total_steps":1000,"remaining_s":1,"pace":1,"written_unix_s":1}"#,
            r#"{"step":500,"total_steps":1000,"remaining_s":1e999,"pace":1,"written_unix_s":1}"#,
            r#"{"step":500"#,
        ] {
            std::fs::write(dir.join(super::files::ETA), bad).unwrap();
            assert_eq!(super::EtaRecord::read(&dir), None, "{bad}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    use super::*;

    #[test]
    fn a_preference_run_that_used_no_label_is_a_failure_and_a_short_one_is_not() {
        use Preferences::*;
        assert_eq!(Preferences::of(true, 0, 100), None);
        assert!(Preferences::of(true, 0, 100).is_failure());
        assert_eq!(Preferences::of(true, 40, 100), Short);
        assert!(!Short.is_failure());
        assert_eq!(Preferences::of(true, 100, 100), Complete);
        assert_eq!(Preferences::of(false, 0, 0), NotAsked);
        assert!(!NotAsked.is_failure());
        // The summary line spells it as docs/run-logs.md says.
        assert_eq!(serde_json::to_string(&None).unwrap(), "\"none\"");
        assert_eq!(serde_json::to_string(&NotAsked).unwrap(), "\"not_asked\"");
    }

    #[test]
    fn a_metrics_line_is_the_json_object_readers_expect() {
        let line = MetricsLine::Eval { step: 1000, eval_return: 12.5, success_rate: None, wall_s: 3.0 };
        let v: serde_json::Value = serde_json::from_str(&line.to_json()).unwrap();
        assert_eq!(v["kind"], "eval");
        assert_eq!(v["step"], 1000);
        assert_eq!(v["eval_return"], 12.5);
        assert!(v["success_rate"].is_null());
        assert_eq!(parse_metrics(&line.to_json()).unwrap(), vec![line]);
    }

    #[test]
    fn a_non_finite_loss_round_trips_as_nan() {
        let line = MetricsLine::TrainEpisode {
            step: 1000,
            episode: 0,
            episode_return: 1.0,
            episode_predicted_return: None,
            steps_per_s: 10.0,
            critic_loss: f64::NAN,
            alpha: 0.1,
            actor_loss: None,
            entropy: None,
            labels: Some(0),
            wall_s: 1.0,
        };
        let json = line.to_json();
        assert!(json.contains(r#""critic_loss":null"#), "{json}");
        let [MetricsLine::TrainEpisode { critic_loss, alpha, .. }] = parse_metrics(&json).unwrap()[..] else {
            panic!("not a train_episode")
        };
        assert!(critic_loss.is_nan());
        assert_eq!(alpha, 0.1);
    }

    #[test]
    fn older_and_newer_lines_still_read() {
        // An older feedback_round (no teacher, no update diagnostics), an unknown kind, and
        // an unknown field.
        let text = concat!(
            r#"{"kind":"feedback_round","step":5,"query_step":4,"round":0,"asked":10,"labelled":9,"#,
            r#""labels_total":10,"dataset":9,"reward_epochs":50,"reward_train_accuracy":0.5,"#,
            r#""reward_loss":0.69,"heldout_pairs":0}"#,
            "\n",
            r#"{"kind":"from_the_future","x":1}"#,
            "\n",
            r#"{"kind":"eval","step":1,"eval_return":2.0,"wall_s":1.0,"new_field":true}"#,
            "\n"
        );
        let lines = parse_metrics(text).unwrap();
        assert!(matches!(lines[0], MetricsLine::FeedbackRound { teacher: None, reward_update_relative: None, .. }));
        assert_eq!(lines[1], MetricsLine::Other);
        assert!(matches!(lines[2], MetricsLine::Eval { success_rate: None, .. }));
    }

    #[test]
    fn a_broken_metrics_line_is_named() {
        let text =
            "{\"kind\":\"eval\",\"step\":1,\"eval_return\":2.0,\"wall_s\":1.0}\n{\"kind\":\"eval\",\"step\":\"x\"}\n";
        let (line, reason) = parse_metrics(text).unwrap_err();
        assert_eq!(line, 2);
        assert!(reason.contains("step") || reason.contains("invalid type"), "{reason}");
    }

    #[test]
    fn label_lines_keep_the_names_older_logs_used() {
        // What the learner wrote before this schema (`format!("{label:?}")`).
        let old = r#"{"episodes":[3,4],"label":"PreferSecond","pair":1,"query":2,"starts":[10,20],"step":7000,"teacher":"oracle"}"#;
        let (good, bad) = parse_labels(&format!("{old}\nnot json\n"));
        assert_eq!(bad, vec![2]);
        assert_eq!(
            good,
            vec![LabelLine {
                query: 2,
                step: 7000,
                pair: 1,
                episodes: [3, 4],
                starts: [10, 20],
                label: Label::PreferSecond,
                teacher: Some("oracle".into())
            }]
        );
        for label in [Label::PreferFirst, Label::PreferSecond, Label::Equal, Label::Skip] {
            let line = LabelLine { label, ..good[0].clone() };
            assert!(line.to_json().contains(&format!("\"label\":\"{label:?}\"")));
            assert_eq!(parse_labels(&line.to_json()).0, vec![line]);
        }
    }
}
