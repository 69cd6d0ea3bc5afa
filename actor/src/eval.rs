//! `reed-actor eval`: a trained policy's deterministic episodes — their true returns (and
//! success on Meta-World) printed, and with `--html` a self-contained player that replays
//! them with the labelling page's renderer (MuJoCo kinematics of each step's `qpos`, drawn
//! on a canvas). For a human-taught run, where the true reward means little, the player is
//! how its teacher sees what the policy learned. `--gif` draws the same pictures without a
//! browser into an animated GIF (`raster.rs`), from the same steps: no episode is run twice.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use reed_common::config::RunConfig;
use reed_common::policy::Policy;
use reed_envs::Kinematics;

use crate::raster::{GifOptions, write_gif};
use crate::service::evaluate;

const PLAYER: &str = include_str!("player.html");

/// One episode as the player draws it.
#[derive(serde::Serialize)]
struct Episode {
    #[serde(rename = "return")]
    ret: f64,
    success: Option<bool>,
    frames: Vec<Vec<f64>>,
    follow: Vec<[f64; 3]>,
}

/// `--gif`: where, which episodes (1-based), and how it is drawn.
pub struct GifRequest {
    pub path: PathBuf,
    pub episodes: Vec<u32>,
    pub options: GifOptions,
}

/// Runs `episodes` episodes of the policy in `run` (its `actor.safetensors`, the task from
/// its `config.toml`), envs seeded `seed`; prints them, writes the player to `html` and the
/// chosen episodes to `gif`.
pub fn eval(run: &Path, episodes: u32, seed: u32, html: Option<&Path>, gif: Option<&GifRequest>) -> Result<()> {
    if let Some(g) = gif {
        anyhow::ensure!(!g.episodes.is_empty(), "--gif-episodes: name at least one episode");
        if let Some(e) = g.episodes.iter().find(|&&e| e == 0 || e > episodes) {
            anyhow::bail!("--gif-episodes {e}: the episodes are 1..={episodes} (--episodes {episodes})");
        }
    }
    let cfg = RunConfig::from_file(&run.join("config.toml"))
        .with_context(|| format!("--policy {}: not a run directory reed can read", run.display()))?;
    let task = cfg.task;
    let weights = run.join("actor.safetensors");
    let bytes = std::fs::read(&weights).with_context(|| format!("reading {}", weights.display()))?;
    let policy = Policy::from_safetensors(&bytes).with_context(|| weights.display().to_string())?;
    let mut env = reed_envs::make(task, seed)?;
    let spec = env.spec().clone();
    anyhow::ensure!(
        (policy.obs_dim(), policy.act_dim()) == (spec.obs_dim, spec.action_dim()),
        "{} is a {}→{} policy; {task} is {}→{}",
        weights.display(),
        policy.obs_dim(),
        policy.act_dim(),
        spec.obs_dim,
        spec.action_dim()
    );
    let mut qpos: Vec<Vec<Vec<f64>>> = Vec::new();
    let mut resets = 0;
    let (returns, successes) = evaluate(&policy, env.as_mut(), episodes, &mut resets, |ep, t, env| {
        if html.is_some() || gif.is_some() {
            if t == 0 {
                qpos.truncate(ep);
                qpos.push(Vec::new());
            }
            qpos[ep].push(env.physics_state().qpos.clone());
        }
    })?;
    println!("| episode | return |{}", if successes.is_empty() { "" } else { " success |" });
    println!("|---:|---:|{}", if successes.is_empty() { "" } else { ":---:|" });
    for (i, r) in returns.iter().enumerate() {
        let s = successes.get(i).map_or(String::new(), |s| format!(" {} |", if *s { "yes" } else { "no" }));
        println!("| {} | {r:.1} |{s}", i + 1);
    }
    let mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
    let rate = (!successes.is_empty()).then(|| {
        format!(", success {:.0}%", 100.0 * successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64)
    });
    eprintln!(
        "{}: {} episodes of {task}, mean return {mean:.1}{}{}",
        run.display(),
        returns.len(),
        rate.unwrap_or_default(),
        if resets > 0 { format!(" ({resets} failed episodes run again)") } else { String::new() }
    );
    if html.is_none() && gif.is_none() {
        return Ok(());
    }
    // Each kept step posed once, for the player and the GIF alike.
    let mut kin = Kinematics::new(task)?;
    let frames: Vec<Vec<reed_envs::Frame>> = qpos
        .iter()
        .map(|steps| steps.iter().map(|q| kin.frame(q)).collect::<Result<_, _>>())
        .collect::<Result<_, _>>()?;
    if let Some(out) = html {
        let round4 = |x: f64| (x * 1e4).round() / 1e4;
        let mut eps = Vec::new();
        for (i, steps) in frames.iter().enumerate() {
            let mut e =
                Episode { ret: returns[i], success: successes.get(i).copied(), frames: Vec::new(), follow: Vec::new() };
            for f in steps {
                e.frames.push(f.poses.iter().copied().map(round4).collect());
                e.follow.push(f.follow.map(round4));
            }
            eps.push(e);
        }
        let data = serde_json::json!({
            "task": task.as_str(), "run": cfg.name, "scene": kin.scene(), "episodes": eps,
        });
        // `</` cannot end the script early: JSON allows `<\/`.
        let data = serde_json::to_string(&data)?.replace("</", "<\\/");
        let page = PLAYER.replace("/*RENDER_JS*/", reed_envs::RENDER_JS).replace("/*DATA*/", &data);
        std::fs::write(out, page).with_context(|| format!("writing {}", out.display()))?;
        eprintln!("player: {} ({:.1} MB)", out.display(), std::fs::metadata(out)?.len() as f64 / 1e6);
    }
    if let Some(g) = gif {
        let chosen: Vec<&[reed_envs::Frame]> = g.episodes.iter().map(|&e| frames[e as usize - 1].as_slice()).collect();
        let r = write_gif(&g.path, kin.scene(), &chosen, &g.options)?;
        let list = g.episodes.iter().map(u32::to_string).collect::<Vec<_>>().join(",");
        eprintln!(
            "gif: {} ({}x{}, {} frames of episode{} {list}, every {} steps at {:.0} frames/s, {:.1} s; {:.2} MB; drawn in {:.1} s)",
            g.path.display(),
            g.options.size.width,
            g.options.size.height,
            r.frames,
            if g.episodes.len() > 1 { "s" } else { "" },
            r.stride,
            r.fps,
            r.seconds,
            r.bytes as f64 / 1e6,
            r.render_s
        );
    }
    Ok(())
}
