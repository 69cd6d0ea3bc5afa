//! Choosing which segment pairs to ask the teacher about (B-Pref's samplers).
//!
//! Candidates are segments of `len` steps cut from the last `episodes` complete episodes:
//! an episode uniformly (with replacement), then a start uniformly in `[0, episode_len − len)`,
//! as B-Pref's `get_queries` does. Disagreement and entropy sampling draw `large_batch · M`
//! candidate pairs and keep the M the ensemble is least sure about.

use rand::Rng;
use tch::{Device, Kind, Tensor};

use crate::replay::{ReplayBuffer, Segment};
use crate::reward::{Preference, RewardEnsemble};

/// B-Pref's six samplers, as the run config names them: uniform; disagreement (largest std
/// across members of P[σ1 ≻ σ0]); entropy (largest mean entropy of that preference); k-center
/// greedy on the pairs' states (each pick farthest from the labelled pairs and the picks so
/// far), alone or on the more uncertain half by disagreement or entropy.
pub use reed_common::config::Sampler as SamplerKind;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QueryError {
    #[error("no complete episode of at least {len} + 1 steps in the replay buffer yet")]
    NoEpisodes { len: usize },
}

/// `n` random segments of `len` steps from the last `episodes` complete episodes.
pub fn sample_segments(
    replay: &ReplayBuffer,
    rng: &mut impl Rng,
    n: usize,
    len: usize,
    episodes: usize,
) -> Result<Vec<Segment>, QueryError> {
    let eligible: Vec<(u64, usize)> =
        replay.last_episodes(episodes).filter(|e| e.len > len).map(|e| (e.id, e.len)).collect();
    if eligible.is_empty() {
        return Err(QueryError::NoEpisodes { len });
    }
    Ok((0..n)
        .map(|_| {
            let (id, ep_len) = eligible[rng.random_range(0..eligible.len())];
            let start = rng.random_range(0..ep_len - len);
            replay.segment(id, start, len).expect("eligible episodes are whole and long enough")
        })
        .collect())
}

/// P[σ1 ≻ σ0] per member and pair: `[members, pairs]`.
pub fn preference_probabilities(ens: &RewardEnsemble, pairs: &[(Segment, Segment)]) -> Tensor {
    let (od, ad) = (ens.cfg.obs_dim, ens.cfg.act_dim);
    let n = pairs.len() as i64;
    let len = (pairs[0].0.obs.len() as i64) / od;
    let stack = |f: &dyn Fn(&Segment) -> &Vec<f32>, d: i64| {
        let v: Vec<f32> = pairs.iter().flat_map(|(a, b)| f(a).iter().chain(f(b).iter()).copied()).collect();
        Tensor::from_slice(&v).view([n, 2, len, d])
    };
    let obs = stack(&|s| &s.obs, od);
    let act = stack(&|s| &s.actions, ad);
    tch::no_grad(|| {
        let per_member: Vec<Tensor> = ens
            .members
            .iter()
            .map(|m| {
                let ret = m.forward(&obs, &act).squeeze_dim(-1).sum_dim_intlist(-1, false, None);
                ret.softmax(-1, None).select(1, 1)
            })
            .collect();
        Tensor::stack(&per_member, 0).to_device(Device::Cpu).to_kind(Kind::Double)
    })
}

/// How unsure the ensemble is about each pair, from `[members, pairs]` probabilities.
pub fn uncertainty(kind: SamplerKind, probs: &Tensor) -> Vec<f64> {
    let score = match kind {
        SamplerKind::Uniform | SamplerKind::KCenter => probs.zeros_like().select(0, 0),
        // Population std (÷ members), as numpy's std in B-Pref.
        SamplerKind::Disagreement | SamplerKind::KCenterDisagreement => probs.std_correction(0, 0, false),
        SamplerKind::Entropy | SamplerKind::KCenterEntropy => {
            let p = probs.clamp(1e-12, 1.0 - 1e-12);
            let q = -&p + 1.0;
            (-(&p * p.log()) - &q * q.log()).mean_dim(0, false, None)
        }
    };
    Vec::<f64>::try_from(score).expect("f64 scores")
}

/// Indices of the `m` largest scores, largest first (ties: lower index first).
pub fn top_m(scores: &[f64], m: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    idx.truncate(m);
    idx
}

/// What a query round asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QuerySpec {
    pub sampler: SamplerKind,
    /// Pairs per round (M).
    pub pairs: usize,
    /// Segment length (50 DMC, 25 Meta-World).
    pub segment_len: usize,
    /// Segments come from this many most recent complete episodes (B-Pref: 100).
    pub episodes: usize,
    /// Candidates per kept pair for the uncertainty samplers (B-Pref: 10).
    pub large_batch: usize,
}

/// B-Pref's `KCenterGreedy`: `k` rows of `candidates` (`[N, F]`), each the one farthest (L2)
/// from `existing` (`[M, F]`, may be empty) and from the rows already picked.
pub fn kcenter_greedy(candidates: &Tensor, existing: &Tensor, k: usize) -> Vec<usize> {
    tch::no_grad(|| {
        let n = candidates.size()[0];
        let mut min_dist = if existing.size()[0] == 0 {
            Tensor::full([n], f64::INFINITY, (Kind::Double, Device::Cpu))
        } else {
            Tensor::cdist(candidates, existing, 2.0, None::<i64>).min_dim(1, false).0.to_kind(Kind::Double)
        };
        let mut picked = Vec::with_capacity(k);
        for _ in 0..k.min(n as usize) {
            let i = min_dist.argmax(0, false).int64_value(&[]);
            picked.push(i as usize);
            let d = Tensor::cdist(candidates, &candidates.narrow(0, i, 1), 2.0, None::<i64>)
                .view([-1])
                .to_kind(Kind::Double);
            min_dist = min_dist.minimum(&d);
            let _ = min_dist.get(i).fill_(f64::NEG_INFINITY);
        }
        picked
    })
}

/// The k-center features of a pair: both segments' states, flattened (B-Pref drops actions).
fn state_features<'a>(pairs: impl Iterator<Item = (&'a [f32], &'a [f32])>) -> (Vec<f32>, i64) {
    let mut v = Vec::new();
    let mut n = 0;
    for (a, b) in pairs {
        v.extend_from_slice(a);
        v.extend_from_slice(b);
        n += 1;
    }
    (v, n)
}

/// M pairs to send to the teacher; `labelled` are the pairs labelled so far (k-center keeps
/// new queries away from them).
pub fn select_pairs(
    q: &QuerySpec,
    ens: &RewardEnsemble,
    replay: &ReplayBuffer,
    labelled: &[Preference],
    rng: &mut impl Rng,
) -> Result<Vec<(Segment, Segment)>, QueryError> {
    let (kind, m, len, episodes) = (q.sampler, q.pairs, q.segment_len, q.episodes);
    let n = if kind == SamplerKind::Uniform { m } else { m * q.large_batch };
    let first = sample_segments(replay, rng, n, len, episodes)?;
    let second = sample_segments(replay, rng, n, len, episodes)?;
    let mut pairs: Vec<(Segment, Segment)> = first.into_iter().zip(second).collect();
    let take = |pairs: Vec<(Segment, Segment)>, keep: Vec<usize>| -> Vec<(Segment, Segment)> {
        let mut slots: Vec<Option<(Segment, Segment)>> = pairs.into_iter().map(Some).collect();
        keep.into_iter().map(|i| slots[i].take().expect("distinct indices")).collect()
    };
    match kind {
        SamplerKind::Uniform => return Ok(pairs),
        SamplerKind::Disagreement | SamplerKind::Entropy => {
            let keep = top_m(&uncertainty(kind, &preference_probabilities(ens, &pairs)), m);
            return Ok(take(pairs, keep));
        }
        SamplerKind::KCenterDisagreement | SamplerKind::KCenterEntropy => {
            let half = (n / 2).max(m);
            let keep = top_m(&uncertainty(kind, &preference_probabilities(ens, &pairs)), half);
            pairs = take(pairs, keep);
        }
        SamplerKind::KCenter => {}
    }
    let (cand, nc) = state_features(pairs.iter().map(|(a, b)| (a.obs.as_slice(), b.obs.as_slice())));
    let (old, no) = state_features(labelled.iter().map(|p| (p.obs[0].as_slice(), p.obs[1].as_slice())));
    let cand = Tensor::from_slice(&cand).view([nc, -1]);
    let width = cand.size()[1];
    let old = if no == 0 {
        Tensor::zeros([0, width], (Kind::Float, Device::Cpu))
    } else {
        Tensor::from_slice(&old).view([no, width])
    };
    let keep = kcenter_greedy(&cand, &old, m);
    Ok(take(pairs, keep))
}
