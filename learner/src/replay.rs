//! The replay buffer: transitions in a ring, with the true reward and the reward model's
//! prediction side by side, and episode boundaries kept so that preference segments can be
//! cut from whole episodes.
//!
//! SAC trains on `pred_reward` once a reward model exists (on `true_reward` before, or in the
//! true-reward baseline); relabelling rewrites `pred_reward` for every stored transition.

use std::collections::VecDeque;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("{field} has {got} values, the buffer stores {want}")]
    Dim { field: &'static str, want: usize, got: usize },
    #[error("relabelling needs {want} rewards (one per stored transition), got {got}")]
    RelabelLen { want: usize, got: usize },
    #[error("segment [{start}, {start}+{len}) does not fit episode {episode} of {episode_len} steps")]
    Segment { episode: u64, start: usize, len: usize, episode_len: usize },
    #[error("episode {0} is no longer (or not yet entirely) in the buffer")]
    EpisodeGone(u64),
    /// A decoded buffer (a checkpoint's) that contradicts itself ([`ReplayBuffer::validate`]).
    #[error("the replay buffer's capacity is 0")]
    NoCapacity,
    #[error("the replay buffer holds {obs}-dim observations and {act}-dim actions, the task {task_obs} and {task_act}")]
    TaskSizes { obs: usize, act: usize, task_obs: usize, task_act: usize },
    #[error("replay column `{name}` has {len} values, not {capacity} × {width}")]
    ColumnLength { name: &'static str, len: usize, capacity: usize, width: usize },
    #[error("replay column `{name}` holds {value} at {index}")]
    NonFinite { name: &'static str, value: f32, index: usize },
    #[error("replay episode {0} is malformed")]
    MalformedEpisode(u64),
    #[error("replay episode {0} reaches outside the stored transitions")]
    EpisodeOutside(u64),
    #[error("an open replay episode reaches past the transitions added")]
    OpenEpisodeOutside,
}

/// One transition as an actor reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub next_obs: &'a [f32],
    pub true_reward: f32,
    /// The state ended the episode (not a time limit): no bootstrapping past it.
    pub terminal: bool,
    /// The episode ended here, by termination or time limit.
    pub episode_end: bool,
    /// The physics `qpos` before the step, for rendering segments.
    pub qpos: &'a [f32],
    /// The reward model's r̂(s, a) when one exists; `None` stores the true reward in the
    /// predicted column too.
    pub predicted_reward: Option<f32>,
}

/// A whole episode still entirely in the buffer.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeSpan {
    pub id: u64,
    /// Global index (count of transitions ever added) of its first step.
    pub first: u64,
    pub len: usize,
    /// Global indices of its steps when they are not consecutive (episodes of several
    /// streams — actors, envs — interleaved); `None`: `first..first + len`.
    steps: Option<Vec<u64>>,
}

impl EpisodeSpan {
    fn global(&self, k: usize) -> u64 {
        self.steps.as_ref().map_or(self.first + k as u64, |s| s[k])
    }
}

/// A segment cut from one episode: `len` consecutive steps.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Segment {
    pub episode: u64,
    pub start: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub true_rewards: Vec<f32>,
    pub qpos: Vec<f32>,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    qpos_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    true_reward: Vec<f32>,
    pred_reward: Vec<f32>,
    not_terminal: Vec<f32>,
    qpos: Vec<f32>,
    /// Transitions ever added; slot of global index g is g % capacity.
    added: u64,
    /// Completed episodes whose every step is still stored, in order of completion.
    episodes: VecDeque<EpisodeSpan>,
    /// The episode being added, per stream: the global indices of its steps so far.
    open: std::collections::BTreeMap<u32, Vec<u64>>,
    next_episode: u64,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, qpos_dim: usize) -> ReplayBuffer {
        assert!(capacity > 0);
        ReplayBuffer {
            capacity,
            obs_dim,
            act_dim,
            qpos_dim,
            obs: vec![0.0; capacity * obs_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            true_reward: vec![0.0; capacity],
            pred_reward: vec![0.0; capacity],
            not_terminal: vec![0.0; capacity],
            qpos: vec![0.0; capacity * qpos_dim],
            added: 0,
            episodes: VecDeque::new(),
            open: Default::default(),
            next_episode: 0,
        }
    }

    /// Transitions stored now (at most `capacity`).
    pub fn len(&self) -> usize {
        (self.added as usize).min(self.capacity)
    }

    pub fn is_empty(&self) -> bool {
        self.added == 0
    }

    /// Transitions ever added.
    pub fn total_added(&self) -> u64 {
        self.added
    }

    /// Whether a decoded buffer (a checkpoint's) is one `push` could have made for these
    /// dimensions: every column `capacity` rows long, every kept episode's steps inside the
    /// stored window. A corrupted file that still decodes fails here, not as an index panic
    /// or a `% 0` later.
    pub fn validate(&self, obs_dim: usize, act_dim: usize) -> Result<(), ReplayError> {
        let c = self.capacity;
        if c == 0 {
            return Err(ReplayError::NoCapacity);
        }
        if (self.obs_dim, self.act_dim) != (obs_dim, act_dim) {
            let (obs, act) = (self.obs_dim, self.act_dim);
            return Err(ReplayError::TaskSizes { obs, act, task_obs: obs_dim, task_act: act_dim });
        }
        let columns = [
            ("obs", self.obs.len(), obs_dim),
            ("next_obs", self.next_obs.len(), obs_dim),
            ("action", self.action.len(), act_dim),
            ("true_reward", self.true_reward.len(), 1),
            ("pred_reward", self.pred_reward.len(), 1),
            ("not_terminal", self.not_terminal.len(), 1),
            ("qpos", self.qpos.len(), self.qpos_dim),
        ];
        for (name, len, width) in columns {
            if c.checked_mul(width) != Some(len) {
                return Err(ReplayError::ColumnLength { name, len, capacity: c, width });
            }
        }
        let values: [(&str, &[f32]); 7] = [
            ("obs", &self.obs),
            ("next_obs", &self.next_obs),
            ("action", &self.action),
            ("true_reward", &self.true_reward),
            ("pred_reward", &self.pred_reward),
            ("not_terminal", &self.not_terminal),
            ("qpos", &self.qpos),
        ];
        for (name, v) in values {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(ReplayError::NonFinite { name, value: v[index], index });
            }
        }
        let oldest = self.added.saturating_sub(c as u64);
        for e in &self.episodes {
            if e.len == 0 || e.steps.as_ref().is_some_and(|s| s.len() != e.len) {
                return Err(ReplayError::MalformedEpisode(e.id));
            }
            if (0..e.len).map(|k| e.global(k)).any(|g| g < oldest || g >= self.added) {
                return Err(ReplayError::EpisodeOutside(e.id));
            }
        }
        if self.open.values().flatten().any(|&g| g >= self.added) {
            return Err(ReplayError::OpenEpisodeOutside);
        }
        Ok(())
    }

    fn check(field: &'static str, want: usize, got: usize) -> Result<(), ReplayError> {
        if want == got { Ok(()) } else { Err(ReplayError::Dim { field, want, got }) }
    }

    /// Appends a transition. Its predicted reward starts as its true reward, so SAC's column is
    /// meaningful before any reward model exists.
    pub fn push(&mut self, t: &Transition) -> Result<(), ReplayError> {
        self.push_from(0, t)
    }

    /// Appends a transition of `stream` (one per env of each actor): episodes of different
    /// streams may interleave; each stream's steps arrive in order.
    pub fn push_from(&mut self, stream: u32, t: &Transition) -> Result<(), ReplayError> {
        Self::check("obs", self.obs_dim, t.obs.len())?;
        Self::check("next_obs", self.obs_dim, t.next_obs.len())?;
        Self::check("action", self.act_dim, t.action.len())?;
        Self::check("qpos", self.qpos_dim, t.qpos.len())?;
        let i = (self.added % self.capacity as u64) as usize;
        self.obs[i * self.obs_dim..][..self.obs_dim].copy_from_slice(t.obs);
        self.next_obs[i * self.obs_dim..][..self.obs_dim].copy_from_slice(t.next_obs);
        self.action[i * self.act_dim..][..self.act_dim].copy_from_slice(t.action);
        self.qpos[i * self.qpos_dim..][..self.qpos_dim].copy_from_slice(t.qpos);
        self.true_reward[i] = t.true_reward;
        self.pred_reward[i] = t.predicted_reward.unwrap_or(t.true_reward);
        self.not_terminal[i] = if t.terminal { 0.0 } else { 1.0 };
        let global = self.added;
        self.added += 1;
        // Episodes whose first step was just overwritten are no longer whole.
        let oldest_kept = self.added.saturating_sub(self.capacity as u64);
        if self.added > self.capacity as u64 {
            self.episodes.retain(|e| e.first >= oldest_kept);
        }
        let open = self.open.entry(stream).or_default();
        open.push(global);
        if t.episode_end {
            let steps = std::mem::take(open);
            let (first, len) = (steps[0], steps.len());
            let consecutive = steps[len - 1] - first == len as u64 - 1;
            if first >= oldest_kept {
                let steps = (!consecutive).then_some(steps);
                self.episodes.push_back(EpisodeSpan { id: self.next_episode, first, len, steps });
            }
            self.next_episode += 1;
        }
        Ok(())
    }

    /// Steps of `stream`'s episode so far (0 between episodes).
    pub fn open_len(&self, stream: u32) -> usize {
        self.open.get(&stream).map_or(0, Vec::len)
    }

    /// Lets go of `stream`'s open episode: its rows stay (SAC samples them) but never form an
    /// episode (segments, k-step pairs). For an episode that cannot be whole: its start was
    /// sent without its end (an actor's env failed and was reset mid-episode).
    pub fn abandon_open(&mut self, stream: u32) {
        self.open.remove(&stream);
    }

    /// [`ReplayBuffer::abandon_open`] for every stream (a resumed run's: none continues).
    pub fn abandon_all_open(&mut self) {
        self.open.clear();
    }

    /// Completed episodes entirely in the buffer, oldest first.
    pub fn episodes(&self) -> impl DoubleEndedIterator<Item = &EpisodeSpan> + ExactSizeIterator {
        self.episodes.iter()
    }

    /// Pairs `(row, later)` of stored rows (oldest first, as [`ReplayBuffer::row`] counts)
    /// where `later` is `k − 1` steps after `row` in the same completed episode: `later`'s
    /// next observation is `s_{t+k}` for `row`'s `s_t`. `k = 1` pairs every stored row with
    /// itself (open episodes included).
    pub fn k_step_pairs(&self, k: usize) -> Vec<(usize, usize)> {
        self.k_step_pairs_as_of(k, self.added)
    }

    /// [`ReplayBuffer::k_step_pairs`] as they were when `added` transitions had been pushed (as
    /// rows of the buffer now): the rows stored then and still stored, the episodes complete
    /// by then. REED's SPR task trained beside SAC (`reed::ahead`) uses it to find again the
    /// transitions a job began on.
    pub fn k_step_pairs_as_of(&self, k: usize, added: u64) -> Vec<(usize, usize)> {
        assert!(k >= 1, "k-step pairs need k ≥ 1");
        assert!(added <= self.added, "pairs as of {added} transitions; {} were added", self.added);
        let oldest = self.added - self.len() as u64;
        let from = oldest.max(added - (added as usize).min(self.capacity) as u64);
        if k == 1 {
            return (from..added).map(|g| ((g - oldest) as usize, (g - oldest) as usize)).collect();
        }
        let mut out = Vec::new();
        // (Episodes are kept in the order they ended: those ended by then come first.)
        for e in self.episodes.iter().take_while(|e| e.len == 0 || e.global(e.len - 1) < added) {
            for j in 0..e.len.saturating_sub(k - 1) {
                let (a, b) = (e.global(j), e.global(j + k - 1));
                if a >= from {
                    out.push(((a - oldest) as usize, (b - oldest) as usize));
                }
            }
        }
        out
    }

    /// The rows it holds at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The last `n` completed episodes (fewer if fewer exist), oldest first.
    pub fn last_episodes(&self, n: usize) -> impl Iterator<Item = &EpisodeSpan> {
        self.episodes.iter().skip(self.episodes.len().saturating_sub(n))
    }

    fn slot(&self, global: u64) -> usize {
        (global % self.capacity as u64) as usize
    }

    /// `len` consecutive steps of episode `episode` from its step `start`.
    pub fn segment(&self, episode: u64, start: usize, len: usize) -> Result<Segment, ReplayError> {
        let span = self.episodes.iter().find(|e| e.id == episode).ok_or(ReplayError::EpisodeGone(episode))?;
        if len == 0 || start + len > span.len {
            return Err(ReplayError::Segment { episode, start, len, episode_len: span.len });
        }
        let mut s = Segment {
            episode,
            start,
            obs: Vec::with_capacity(len * self.obs_dim),
            actions: Vec::with_capacity(len * self.act_dim),
            true_rewards: Vec::with_capacity(len),
            qpos: Vec::with_capacity(len * self.qpos_dim),
        };
        for k in 0..len {
            let i = self.slot(span.global(start + k));
            s.obs.extend_from_slice(&self.obs[i * self.obs_dim..][..self.obs_dim]);
            s.actions.extend_from_slice(&self.action[i * self.act_dim..][..self.act_dim]);
            s.true_rewards.push(self.true_reward[i]);
            s.qpos.extend_from_slice(&self.qpos[i * self.qpos_dim..][..self.qpos_dim]);
        }
        Ok(s)
    }

    /// Rewrites the predicted reward of every stored transition, oldest first.
    pub fn relabel(&mut self, predicted: &[f32]) -> Result<(), ReplayError> {
        let n = self.len();
        if predicted.len() != n {
            return Err(ReplayError::RelabelLen { want: n, got: predicted.len() });
        }
        let oldest = self.added - n as u64;
        for (k, &r) in predicted.iter().enumerate() {
            let i = self.slot(oldest + k as u64);
            self.pred_reward[i] = r;
        }
        Ok(())
    }

    /// Stored (obs, action) pairs oldest first, as relabelling feeds them to the reward model.
    pub fn for_each_stored(&self, mut f: impl FnMut(&[f32], &[f32])) {
        let n = self.len();
        let oldest = self.added - n as u64;
        for k in 0..n as u64 {
            let i = self.slot(oldest + k);
            f(&self.obs[i * self.obs_dim..][..self.obs_dim], &self.action[i * self.act_dim..][..self.act_dim]);
        }
    }

    /// Row `k` of the stored transitions, oldest first: `(obs, action, next_obs, pred_reward,
    /// true_reward, not_terminal)`. Batches for SAC are gathered from these rows.
    pub fn row(&self, k: usize) -> (&[f32], &[f32], &[f32], f32, f32, f32) {
        assert!(k < self.len());
        let i = self.slot(self.added - self.len() as u64 + k as u64);
        (
            &self.obs[i * self.obs_dim..][..self.obs_dim],
            &self.action[i * self.act_dim..][..self.act_dim],
            &self.next_obs[i * self.obs_dim..][..self.obs_dim],
            self.pred_reward[i],
            self.true_reward[i],
            self.not_terminal[i],
        )
    }
}

/// Which reward column a batch carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RewardColumn {
    True,
    Predicted,
}

/// Rows gathered for a training batch, flat and row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BatchRows {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub not_terminal: Vec<f32>,
}

impl ReplayBuffer {
    /// Gathers the stored rows `rows` (0 = oldest) into `out`, reusing its allocations.
    pub fn gather(&self, rows: &[usize], column: RewardColumn, out: &mut BatchRows) {
        out.obs.clear();
        out.action.clear();
        out.reward.clear();
        out.next_obs.clear();
        out.not_terminal.clear();
        for &k in rows {
            let (o, a, n, pred, truth, nt) = self.row(k);
            out.obs.extend_from_slice(o);
            out.action.extend_from_slice(a);
            out.next_obs.extend_from_slice(n);
            out.reward.push(match column {
                RewardColumn::True => truth,
                RewardColumn::Predicted => pred,
            });
            out.not_terminal.push(nt);
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_streams_keep_their_episodes_whole() {
        let mut b = ReplayBuffer::new(100, 1, 1, 1);
        for t in 0..6 {
            for stream in 0..2u32 {
                let v = [stream as f32 * 100.0 + t as f32];
                let tr = Transition {
                    obs: &v,
                    action: &v,
                    next_obs: &v,
                    true_reward: v[0],
                    terminal: false,
                    episode_end: t == 5,
                    qpos: &v,
                    predicted_reward: None,
                };
                b.push_from(stream, &tr).unwrap();
            }
        }
        let eps: Vec<_> = b.episodes().map(|e| (e.id, e.first, e.len)).collect();
        assert_eq!(eps, [(0, 0, 6), (1, 1, 6)]);
        assert_eq!(b.segment(1, 2, 3).unwrap().true_rewards, [102.0, 103.0, 104.0]);
        assert_eq!(b.segment(0, 0, 6).unwrap().true_rewards, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        // k = 3: s_t's s_{t+3} is the next obs of the row 2 steps later in the same stream
        // (rows interleave: stream 0 at even rows), never across streams or episodes.
        let pairs = b.k_step_pairs(3);
        assert_eq!(pairs.len(), 2 * 4);
        for (r, later) in pairs {
            let (o, _, _, _, _, _) = b.row(r);
            let (_, _, n, _, _, _) = b.row(later);
            assert_eq!(o[0] + 2.0, n[0], "row {r} → {later}");
        }
        assert_eq!(b.k_step_pairs(1).len(), 12);
    }

    /// REED's task beside SAC finds its transitions again from `total_added` alone: the pairs
    /// as of an earlier moment are exactly those there were then, as rows of the buffer now,
    /// for k = 1 (every row) and k > 1 (episodes ended by then; one open then is left out).
    #[test]
    fn pairs_as_of_an_earlier_moment_are_the_pairs_there_were_then() {
        let mut buf = ReplayBuffer::new(100, 2, 1, 1);
        fill(&mut buf, 0, 2, 10);
        // Half of episode 2: open at the snapshot.
        fill_part(&mut buf, 2, 5);
        let added = buf.total_added();
        let then: Vec<_> = [1, 3].iter().map(|&k| buf.k_step_pairs(k)).collect();
        assert_eq!(then[1].len(), 2 * 8, "episode 2 is open: no k-step pairs of it yet");
        fill_part_from(&mut buf, 2, 5, 10);
        fill(&mut buf, 3, 2, 10);
        for (k, want) in [1, 3].iter().zip(&then) {
            assert_eq!(&buf.k_step_pairs_as_of(*k, added), want, "k = {k}");
            assert_ne!(&buf.k_step_pairs(*k), want, "k = {k}: more now");
        }
    }

    /// Steps `from..to` of episode `e` (as [`fill`] makes them), the last ending it if it is
    /// step 9.
    fn fill_part_from(buf: &mut ReplayBuffer, e: usize, from: usize, to: usize) {
        for t in from..to {
            let (o, n) = ([e as f32, t as f32], [e as f32, t as f32 + 1.0]);
            buf.push(&Transition {
                obs: &o,
                action: &[0.0],
                next_obs: &n,
                true_reward: 0.0,
                terminal: false,
                episode_end: t == 9,
                qpos: &[0.0],
                predicted_reward: None,
            })
            .unwrap();
        }
    }

    fn fill_part(buf: &mut ReplayBuffer, e: usize, to: usize) {
        fill_part_from(buf, e, 0, to);
    }

    /// Pushes `episodes` episodes of `len` steps; step t of episode e has obs [e, t] and reward e·100 + t.
    fn fill(buf: &mut ReplayBuffer, first_episode: usize, episodes: usize, len: usize) {
        for e in first_episode..first_episode + episodes {
            for t in 0..len {
                let (o, n) = ([e as f32, t as f32], [e as f32, t as f32 + 1.0]);
                buf.push(&Transition {
                    obs: &o,
                    action: &[t as f32],
                    next_obs: &n,
                    true_reward: (e * 100 + t) as f32,
                    terminal: false,
                    episode_end: t + 1 == len,
                    qpos: &[e as f32],
                    predicted_reward: None,
                })
                .unwrap();
            }
        }
    }

    #[test]
    fn segments_come_from_whole_episodes_only() {
        let mut buf = ReplayBuffer::new(25, 2, 1, 1);
        fill(&mut buf, 0, 3, 10); // 30 transitions into 25 slots: episode 0 is partly overwritten
        let ids: Vec<u64> = buf.episodes().map(|e| e.id).collect();
        assert_eq!(ids, [1, 2]);
        assert_eq!(buf.segment(0, 0, 3), Err(ReplayError::EpisodeGone(0)));
        let s = buf.segment(2, 4, 3).unwrap();
        assert_eq!(s.true_rewards, [204.0, 205.0, 206.0]);
        assert_eq!(s.obs, [2.0, 4.0, 2.0, 5.0, 2.0, 6.0]);
        assert_eq!(s.actions, [4.0, 5.0, 6.0]);
        assert_eq!(s.qpos, [2.0, 2.0, 2.0]);
        assert!(matches!(buf.segment(2, 8, 3), Err(ReplayError::Segment { .. })));
        assert_eq!(buf.last_episodes(1).map(|e| e.id).collect::<Vec<_>>(), [2]);
    }

    #[test]
    fn relabel_rewrites_predicted_rewards_in_age_order_and_leaves_true_ones() {
        let mut buf = ReplayBuffer::new(8, 2, 1, 1);
        fill(&mut buf, 0, 2, 6); // 12 pushes: the ring wrapped
        let pred: Vec<f32> = (0..8).map(|k| -(k as f32)).collect();
        buf.relabel(&pred).unwrap();
        for k in 0..8 {
            let (obs, _, _, p, r, not_terminal) = buf.row(k);
            assert_eq!(p, -(k as f32));
            // Oldest stored is global index 4: episode 0, step 4.
            let g = 4 + k;
            assert_eq!(r, ((g / 6) * 100 + g % 6) as f32);
            assert_eq!(obs, [(g / 6) as f32, (g % 6) as f32]);
            assert_eq!(not_terminal, 1.0);
        }
        assert_eq!(buf.relabel(&[0.0; 3]), Err(ReplayError::RelabelLen { want: 8, got: 3 }));
        let mut seen = 0;
        buf.for_each_stored(|o, _| {
            assert_eq!(o[1], ((4 + seen) % 6) as f32);
            seen += 1;
        });
        assert_eq!(seen, 8);
    }

    #[test]
    fn wrong_sizes_are_refused() {
        let mut buf = ReplayBuffer::new(4, 2, 1, 1);
        let err = buf
            .push(&Transition {
                obs: &[0.0; 3],
                action: &[0.0],
                next_obs: &[0.0; 2],
                true_reward: 0.0,
                terminal: false,
                episode_end: false,
                qpos: &[0.0],
                predicted_reward: None,
            })
            .unwrap_err();
        assert_eq!(err.to_string(), "obs has 3 values, the buffer stores 2");
        assert!(buf.is_empty());
    }
}
