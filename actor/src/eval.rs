//! `reed-actor eval`: a trained policy's deterministic episodes — their true returns (and
//! success on Meta-World) printed, and with `--html` a self-contained player that replays
//! them with the labelling page's renderer (MuJoCo kinematics of each step's `qpos`, drawn
//! on a canvas). For a human-taught run, where the true reward means little, the player is
//! how its teacher sees what the policy learned.

use std::path::Path;

use anyhow::{Context, Result};
use reed_common::config::RunConfig;
use reed_common::policy::Policy;
use reed_envs::Kinematics;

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

/// Runs `episodes` episodes of the policy in `run` (its `actor.safetensors`, the task from
/// its `config.toml`), envs seeded `seed`; prints them, writes the player to `html`.
pub fn eval(run: &Path, episodes: u32, seed: u32, html: Option<&Path>) -> Result<()> {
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
        if html.is_some() {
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
    if let Some(out) = html {
        let mut kin = Kinematics::new(task)?;
        let round4 = |x: f64| (x * 1e4).round() / 1e4;
        let mut eps = Vec::new();
        for (i, steps) in qpos.iter().enumerate() {
            let mut e =
                Episode { ret: returns[i], success: successes.get(i).copied(), frames: Vec::new(), follow: Vec::new() };
            for q in steps {
                let f = kin.frame(q)?;
                e.frames.push(f.poses.into_iter().map(round4).collect());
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
    Ok(())
}
