//! How good and how steady the reward model is, measured after every feedback round:
//!
//! - **held-out accuracy**: before the model trains on a round's labels, how many of that
//!   round's strict preferences (left or right) it already orders correctly — labels it has
//!   never seen;
//! - **correlation** of the predicted with the true reward over every transition in replay
//!   (Pearson's r; the task's reward is what the labels are a noisy view of);
//! - **stability**: on a fixed probe of replay transitions, how much one update moves the
//!   predictions — the mean squared change, and that over the previous predictions'
//!   variance (scale-free). The REED paper reads lower values as a steadier reward.

use reed_common::Label;

use crate::replay::{ReplayBuffer, Segment};

/// Fraction of `pairs` with a strict label whose order the predicted segment returns agree
/// with, and how many such pairs there were (`None` if there were none).
pub fn preference_accuracy(
    predict: impl Fn(&[f32], &[f32]) -> Vec<f32>,
    pairs: &[(Segment, Segment)],
    labels: &[Label],
) -> Option<(f64, usize)> {
    let ret = |s: &Segment| predict(&s.obs, &s.actions).iter().map(|&r| r as f64).sum::<f64>();
    let (mut right, mut n) = (0, 0);
    for ((a, b), label) in pairs.iter().zip(labels) {
        let second_better = match label {
            Label::PreferFirst => false,
            Label::PreferSecond => true,
            Label::Equal | Label::Skip => continue,
        };
        n += 1;
        if (ret(b) > ret(a)) == second_better {
            right += 1;
        }
    }
    (n > 0).then(|| (right as f64 / n as f64, n))
}

/// Pearson's correlation of `x` and `y` (`None` if either is constant or they are empty).
pub fn pearson(x: &[f32], y: &[f32]) -> Option<f64> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let mean = |v: &[f32]| v[..n].iter().map(|&a| a as f64).sum::<f64>() / n as f64;
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (dx, dy) = (x[i] as f64 - mx, y[i] as f64 - my);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Predicted vs true reward over every stored transition (after relabelling).
pub fn replay_correlation(replay: &ReplayBuffer) -> Option<f64> {
    let (mut pred, mut truth) = (Vec::with_capacity(replay.len()), Vec::with_capacity(replay.len()));
    for k in 0..replay.len() {
        let (_, _, _, p, t, _) = replay.row(k);
        pred.push(p);
        truth.push(t);
    }
    pearson(&pred, &truth)
}

/// How far one update moved the predictions on the probe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateChange {
    /// Mean over the probe of (r̂ₖ − r̂ₖ₋₁)².
    pub mean_sq: f64,
    /// `mean_sq` over the variance of r̂ₖ₋₁ on the probe.
    pub relative: f64,
}

/// A fixed sample of replay transitions, drawn once, that every update is measured on.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StabilityProbe {
    obs: Vec<f32>,
    act: Vec<f32>,
    last: Option<Vec<f32>>,
}

impl StabilityProbe {
    /// `n` transitions evenly spaced over what `replay` holds (no random draw: the run's
    /// random stream stays what it would be without diagnostics).
    pub fn draw(replay: &ReplayBuffer, n: usize) -> StabilityProbe {
        let (mut obs, mut act) = (Vec::new(), Vec::new());
        let len = replay.len();
        for k in 0..if len == 0 { 0 } else { n } {
            let (o, a, ..) = replay.row(k * len / n);
            obs.extend_from_slice(o);
            act.extend_from_slice(a);
        }
        StabilityProbe { obs, act, last: None }
    }

    /// Predictions of the updated model on the probe; the change since the previous call.
    pub fn observe(&mut self, predict: impl Fn(&[f32], &[f32]) -> Vec<f32>) -> Option<UpdateChange> {
        if self.obs.is_empty() {
            return None;
        }
        let now = predict(&self.obs, &self.act);
        let change = self.last.as_ref().map(|prev| {
            let n = prev.len() as f64;
            let mean_sq = prev.iter().zip(&now).map(|(&a, &b)| ((b - a) as f64).powi(2)).sum::<f64>() / n;
            let m = prev.iter().map(|&a| a as f64).sum::<f64>() / n;
            let var = prev.iter().map(|&a| (a as f64 - m).powi(2)).sum::<f64>() / n;
            UpdateChange { mean_sq, relative: if var > 0.0 { mean_sq / var } else { f64::NAN } }
        });
        self.last = Some(now);
        change
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(obs: Vec<f32>) -> Segment {
        let n = obs.len();
        Segment { episode: 0, start: 0, obs, actions: vec![0.0; n], true_rewards: vec![0.0; n], qpos: vec![] }
    }

    #[test]
    fn accuracy_counts_strict_labels_only() {
        // r̂ = obs: segment returns 3 and 1.
        let pairs = vec![(seg(vec![1.0, 2.0]), seg(vec![0.5, 0.5])); 4];
        let labels = [Label::PreferFirst, Label::PreferSecond, Label::Equal, Label::Skip];
        let (acc, n) = preference_accuracy(|o, _| o.to_vec(), &pairs, &labels).unwrap();
        assert_eq!((acc, n), (0.5, 2));
        assert_eq!(preference_accuracy(|o, _| o.to_vec(), &pairs[..1], &[Label::Equal]), None);
    }

    #[test]
    fn pearson_known_values() {
        assert!((pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.5]).unwrap() - 0.997949).abs() < 1e-6);
        assert_eq!(pearson(&[1.0, 2.0], &[-1.0, -2.0]), Some(-1.0));
        assert_eq!(pearson(&[1.0, 1.0], &[0.0, 2.0]), None);
    }

    #[test]
    fn the_probe_measures_the_change_between_updates() {
        let mut probe = StabilityProbe { obs: vec![0.0, 1.0, 2.0, 3.0], act: vec![0.0; 4], last: None };
        assert_eq!(probe.observe(|o, _| o.to_vec()), None, "no earlier update to compare with");
        let c = probe.observe(|o, _| o.iter().map(|x| x + 2.0).collect()).unwrap();
        // Every prediction moved by 2; the earlier ones had variance 1.25.
        assert_eq!(c.mean_sq, 4.0);
        assert!((c.relative - 4.0 / 1.25).abs() < 1e-12);
    }
}
