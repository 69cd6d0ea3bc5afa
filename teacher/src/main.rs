//! `reed-teacher`: answers segment-pair queries. `label` tries a scripted teacher offline.

#![forbid(unsafe_code)]

use reed_net::session::Zenoh as _;
use std::io::Read;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use reed_common::Label;
use reed_teacher::{ScriptedTeacher, TeacherKind, Thresholds};
use serde::Deserialize;

#[derive(Parser)]
#[command(name = "reed-teacher", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Read a JSON array of pairs `{"r1":[...],"r2":[...]}` (per-step true rewards) on stdin;
    /// print a JSON array with one label per pair: 0 (first preferred), 1 (second), "equal"
    /// or "skip".
    Label {
        /// oracle, mistake, noisy, skip, myopic or equal.
        #[arg(long)]
        kind: TeacherKind,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Drop pairs whose larger segment return is ≤ this (the skip teacher needs it).
        #[arg(long)]
        thres_skip: Option<f64>,
        /// Label Equal when the segment returns differ by less than this (the equal teacher needs it).
        #[arg(long)]
        thres_equal: Option<f64>,
    },
    /// Answer a run's queries over zenoh until stopped: with a scripted teacher (`--kind`)
    /// or with people labelling in a browser (`--human`).
    Serve {
        /// The run to serve (its keys are under reed/<run>/).
        #[arg(long)]
        run: String,
        /// oracle, mistake, noisy, skip, myopic or equal.
        #[arg(long, required_unless_present = "human", conflicts_with = "human")]
        kind: Option<TeacherKind>,
        /// Serve a labelling page and answer with the labels people give there.
        #[arg(long)]
        human: bool,
        /// Where the labelling page is served (--human; `--listen` is zenoh's).
        #[arg(long, default_value = "127.0.0.1:8737", requires = "human")]
        page: std::net::SocketAddr,
        /// Allow --page on an address other than loopback.
        #[arg(long, requires = "human")]
        allow_remote: bool,
        /// Keeps the label log (labels.jsonl) and the page's token (--human; default
        /// reed-human/<run>).
        #[arg(long, requires = "human")]
        state_dir: Option<std::path::PathBuf>,
        /// Seconds a round's last label can still be undone before it is sent (--human).
        #[arg(long, default_value_t = 3.0, requires = "human", value_parser = reed_common::config::parse_seconds)]
        undo_grace_s: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// B-Pref's ε² skip/equal thresholds after the first round (compatibility).
        #[arg(long)]
        bpref_eps_squared: bool,
        /// This teacher's id.
        #[arg(long, default_value = "scripted")]
        id: String,
        /// Answer each new query this many seconds after it arrives (a slow teacher).
        #[arg(long, default_value_t = 0.0, value_parser = reed_common::config::parse_seconds)]
        delay_s: f64,
        #[command(flatten)]
        transport: reed_net::session::TransportArgs,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Pair {
    r1: Vec<f64>,
    r2: Vec<f64>,
}

fn label(kind: TeacherKind, seed: u64, thres_skip: Option<f64>, thres_equal: Option<f64>) -> Result<()> {
    if kind == TeacherKind::Skip && thres_skip.is_none() {
        bail!("the skip teacher needs --thres-skip (B-Pref: 0.1 × mean episode return × segment / episode length)");
    }
    if kind == TeacherKind::Equal && thres_equal.is_none() {
        bail!("the equal teacher needs --thres-equal (B-Pref: 0.1 × mean episode return × segment / episode length)");
    }
    let mut input = String::new();
    std::io::stdin().read_to_string(&mut input).context("reading stdin")?;
    let pairs: Vec<Pair> =
        serde_json::from_str(&input).context("stdin must be a JSON array of {\"r1\":[...],\"r2\":[...]}")?;
    let mut teacher = ScriptedTeacher::new(kind, seed);
    teacher.set_thresholds(Thresholds { skip: thres_skip.unwrap_or(0.0), equal: thres_equal.unwrap_or(0.0) });
    let pairs: Vec<(Vec<f64>, Vec<f64>)> = pairs.into_iter().map(|p| (p.r1, p.r2)).collect();
    let labels: Vec<serde_json::Value> = teacher
        .label_all(&pairs)?
        .into_iter()
        .map(|l| match l {
            Label::PreferFirst => 0.into(),
            Label::PreferSecond => 1.into(),
            Label::Equal => "equal".into(),
            Label::Skip => "skip".into(),
        })
        .collect();
    println!("{}", serde_json::Value::Array(labels));
    Ok(())
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    match Cli::parse().command {
        Command::Label { kind, seed, thres_skip, thres_equal } => label(kind, seed, thres_skip, thres_equal),
        Command::Serve {
            run,
            kind,
            human,
            page,
            allow_remote,
            state_dir,
            undo_grace_s,
            seed,
            bpref_eps_squared,
            id,
            delay_s,
            transport,
        } => {
            reed_common::init_logging();
            let keys = reed_common::keys::RunKeys::new(&run)?;
            let session = transport.apply(&Default::default())?.open()?;
            if human {
                let opts = reed_teacher::human::HumanOptions {
                    listen: page,
                    allow_remote,
                    state_dir: state_dir.unwrap_or_else(|| std::path::Path::new("reed-human").join(&run)),
                    id: if id == "scripted" { "human".to_string() } else { id },
                    undo_grace: std::time::Duration::from_secs_f64(undo_grace_s.clamp(0.0, 3600.0)),
                    lease: std::time::Duration::from_secs(60),
                };
                reed_teacher::human::serve(&session, &keys, &opts)?;
                return Ok(());
            }
            let kind = kind.expect("clap requires --kind without --human");
            reed_teacher::service::TeacherService {
                kind,
                seed,
                bpref_eps_squared,
                id,
                delay: std::time::Duration::from_secs_f64(delay_s.max(0.0)),
            }
            .serve(&session, &keys)?;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_command_line_is_well_formed() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
