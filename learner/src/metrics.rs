//! `metrics.jsonl`: one [`MetricsLine`] per line (the schema is `reed_common::runlog`'s),
//! flushed per line; the same numbers as TensorBoard scalars in `tb/` beside it
//! (`tensorboard.rs`), with the run's config (text and hyperparameters) and, for SAC, the
//! means of every update's numbers between `train_episode` lines (`update/*`: the line itself
//! carries only the last update's).

use std::io::Write;
use std::path::Path;

use reed_common::runlog::MetricsLine;

use crate::error::{CoreError, io};
use crate::sac::UpdateStats;
use crate::tensorboard::{EventWriter, flatten_toml};

/// JSON lines, flushed per line so a crash loses at most the line being written.
pub struct Metrics {
    file: std::fs::File,
    tb: EventWriter,
    window: UpdateWindow,
}

/// A running mean.
#[derive(Debug, Default, Clone, Copy)]
struct Mean {
    sum: f64,
    n: u64,
}

impl Mean {
    fn add(&mut self, v: Option<f64>) {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            (self.sum, self.n) = (self.sum + v, self.n + 1);
        }
    }
    fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / self.n as f64)
    }
}

/// SAC's updates since the last `train_episode` line (not in checkpoints: a resumed run's
/// first window starts at the resume).
#[derive(Debug, Default)]
struct UpdateWindow {
    updates: u64,
    critic_loss: Mean,
    actor_loss: Mean,
    alpha_loss: Mean,
    alpha: Mean,
    entropy: Mean,
}

impl UpdateWindow {
    /// `update/<field>` means (and `update/updates`, how many), empty when none happened.
    fn take(&mut self) -> Vec<(String, f32)> {
        let w = std::mem::take(self);
        if w.updates == 0 {
            return Vec::new();
        }
        let mut out = vec![("update/updates".to_string(), w.updates as f32)];
        for (k, m) in [
            ("critic_loss", w.critic_loss),
            ("actor_loss", w.actor_loss),
            ("alpha_loss", w.alpha_loss),
            ("alpha", w.alpha),
            ("entropy", w.entropy),
        ] {
            out.extend(m.get().map(|v| (format!("update/{k}"), v as f32)));
        }
        out
    }
}

/// A new event file in `tb/` beside `path`; `fresh`: the directory's old events go first.
fn event_writer(path: &Path, fresh: bool) -> Result<EventWriter, CoreError> {
    let dir = path.parent().unwrap_or(Path::new(".")).join("tb");
    if fresh && dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(format!("clearing {}", dir.display())))?;
    }
    EventWriter::create(&dir).map_err(io(format!("creating TensorBoard events in {}", dir.display())))
}

impl Metrics {
    pub fn create(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::File::create(path).map_err(io(format!("creating {}", path.display())))?;
        // A fresh run's events start afresh, as its metrics do.
        Ok(Metrics { file, tb: event_writer(path, true)?, window: UpdateWindow::default() })
    }
    /// Continues an existing `metrics.jsonl` (a resumed run).
    pub fn append(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(format!("opening {}", path.display())))?;
        Ok(Metrics { file, tb: event_writer(path, false)?, window: UpdateWindow::default() })
    }

    /// A fresh run's config (`toml`, the resolved one with every default filled in), on
    /// TensorBoard at step 0: as text (tag `config`, a TOML code block) and as the HParams
    /// plugin's hyperparameters (`sac.lr`, `pebble.teacher`, …).
    pub fn run_config(&mut self, toml: &str) -> Result<(), CoreError> {
        let hparams = flatten_toml(toml)
            .map_err(|e| CoreError::Config { field: "config.toml", reason: format!("does not read back: {e}") })?;
        let tb = io("writing the config to TensorBoard");
        self.tb.text(0, "config", &format!("```toml\n{}\n```", toml.trim_end())).map_err(tb)?;
        self.tb.hparams(&hparams).map_err(io("writing the hyperparameters to TensorBoard"))
    }

    /// One SAC update's numbers, for the next `train_episode` line's `update/*` means.
    pub fn sac_update(&mut self, s: &UpdateStats) {
        let w = &mut self.window;
        w.updates += 1;
        w.critic_loss.add(Some(s.critic_loss));
        w.actor_loss.add(s.actor_loss);
        w.alpha_loss.add(s.alpha_loss);
        w.alpha.add(Some(s.alpha));
        w.entropy.add(s.entropy);
    }
    pub fn write(&mut self, line: &MetricsLine) -> Result<(), CoreError> {
        // One write per line, so a kill leaves whole lines (a resume cuts back to the
        // checkpoint's length in any case).
        let v = serde_json::to_value(line).expect("a metrics line serialises");
        let mut text = v.to_string();
        text.push('\n');
        self.file.write_all(text.as_bytes()).map_err(io("writing metrics.jsonl"))?;
        self.tb.metrics_line(&v).map_err(io("writing TensorBoard events"))?;
        if let (MetricsLine::TrainEpisode { step, .. }, false) = (line, self.window.updates == 0) {
            let means = self.window.take();
            self.tb.scalars(*step as i64, &means).map_err(io("writing TensorBoard events"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(step: u64) -> MetricsLine {
        MetricsLine::TrainEpisode {
            step,
            episode: 0,
            episode_return: 1.0,
            episode_predicted_return: None,
            steps_per_s: 10.0,
            critic_loss: 9.0,
            alpha: 0.1,
            actor_loss: None,
            entropy: None,
            labels: None,
            wall_s: 1.0,
        }
    }

    fn stats(critic_loss: f64, actor_loss: Option<f64>) -> UpdateStats {
        UpdateStats { critic_loss, actor_loss, alpha_loss: None, alpha: 0.25, entropy: None, target_updated: false }
    }

    #[test]
    fn update_means_cover_the_updates_since_the_last_episode_line() {
        let dir = std::env::temp_dir().join(format!("reed-metrics-window-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = Metrics::create(&dir.join(reed_common::runlog::files::METRICS)).unwrap();
        m.write(&episode(10)).unwrap(); // no update yet: no window
        for (c, a) in [(1.0, Some(4.0)), (2.0, None), (6.0, Some(8.0))] {
            m.sac_update(&stats(c, a));
        }
        m.write(&episode(20)).unwrap();
        m.sac_update(&stats(0.5, None));
        m.write(&episode(30)).unwrap();
        drop(m);
        let tb = std::fs::read_dir(dir.join("tb")).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(tb).unwrap();
        // `Summary.Value { tag = 1, simple_value = 2 }`: each tag's values, in order.
        let values = |tag: &str| -> Vec<f32> {
            let mut key = vec![0x0a, tag.len() as u8];
            key.extend_from_slice(tag.as_bytes());
            key.push(0x15);
            (0..bytes.len().saturating_sub(key.len() + 4))
                .filter(|&i| bytes[i..].starts_with(&key))
                .map(|i| f32::from_le_bytes(bytes[i + key.len()..i + key.len() + 4].try_into().unwrap()))
                .collect()
        };
        assert_eq!(values("update/updates"), vec![3.0, 1.0]);
        assert_eq!(values("update/critic_loss"), vec![3.0, 0.5]);
        assert_eq!(values("update/actor_loss"), vec![6.0], "a window without actor updates has no actor mean");
        assert_eq!(values("update/alpha"), vec![0.25, 0.25]);
        assert!(values("update/alpha_loss").is_empty());
        // The line's own numbers are there as before: the last update's.
        assert_eq!(values("train_episode/critic_loss"), vec![9.0, 9.0, 9.0]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_config_that_is_not_toml_is_refused() {
        let dir = std::env::temp_dir().join(format!("reed-metrics-config-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = Metrics::create(&dir.join(reed_common::runlog::files::METRICS)).unwrap();
        assert!(matches!(m.run_config("seed = = 1"), Err(CoreError::Config { .. })));
        m.run_config("seed = 1\n[sac]\nlr = 0.001\n").unwrap();
        std::fs::remove_dir_all(&dir).ok();
    }
}
