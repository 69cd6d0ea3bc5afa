//! Transport measurements over real zenoh sessions on loopback tcp.
//!
//! - `transport`: an "actor" session publishes cheetah-sized transition batches as fast as
//!   `Block` congestion control lets it, a "learner" session decodes them from a FIFO
//!   subscription (msgs/s, transitions/s, MB/s, losses); then policy updates of the quick and
//!   paper actor sizes go the other way, and the time from `put` to the subscriber's decode is
//!   the broadcast latency.
//! - `actor-sink`: stands in for the learner of a run — grants every joining actor unlimited
//!   credit and counts the transitions it receives — so the env steps/s that N real actor
//!   processes produce can be measured (`bench/transport.sh` starts them).

use std::time::{Duration, Instant};

use anyhow::{Result, ensure};
use reed_common::keys::RunKeys;
use reed_common::transport::TransportConfig;
use reed_net::session::{
    DropCounter, Zenoh as _, data_publisher, decode_sample, fifo_subscriber, latest_subscriber, put,
};
use reed_net::wire::{Join, Pace, PolicyUpdate, TransitionBatch, decode, encode};

fn batch(n: usize, seq: u64) -> TransitionBatch {
    let (o, a, q) = (17usize, 6usize, 9usize);
    TransitionBatch {
        actor: "a0".into(),
        incarnation: 1,
        seq,
        env: 0,
        policy_version: 1,
        obs_dim: o as u32,
        act_dim: a as u32,
        qpos_dim: q as u32,
        obs: (0..n * o).map(|i| i as f32 * 0.001).collect(),
        action: vec![0.1; n * a],
        sample: vec![],
        next_obs: (0..n * o).map(|i| i as f32 * 0.002).collect(),
        reward: vec![0.5; n],
        terminal: vec![false; n],
        episode_end: vec![false; n],
        qpos: vec![0.2; n * q],
    }
}

fn pair(port: u16) -> Result<(zenoh::Session, zenoh::Session)> {
    let ep = format!("tcp/127.0.0.1:{port}");
    let learner = TransportConfig { listen: vec![ep.clone()], ..Default::default() }.open()?;
    let actor = TransportConfig { connect: vec![ep], ..Default::default() }.open()?;
    std::thread::sleep(Duration::from_millis(500));
    Ok((learner, actor))
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub fn transport(port: u16, batches: u64, steps_per_batch: usize) -> Result<()> {
    let (learner, actor) = pair(port)?;
    let keys = RunKeys::new("bench")?;
    let sub = fifo_subscriber(&learner, keys.all_transitions(), 1024)?;
    let publisher = data_publisher(&actor, keys.transitions("a0")?)?;
    let payload = encode(&batch(steps_per_batch, 0));
    let drops = DropCounter::default();
    std::thread::sleep(Duration::from_millis(300));
    let t0 = Instant::now();
    let sender = std::thread::spawn(move || -> Result<()> {
        for seq in 0..batches {
            let mut b = batch(steps_per_batch, seq);
            b.seq = seq;
            put(&publisher, &b)?;
        }
        Ok(())
    });
    let (mut got, mut bytes, mut next) = (0u64, 0u64, 0u64);
    let mut out_of_order = 0u64;
    while got < batches {
        let Ok(Some(s)) = sub.recv_timeout(Duration::from_secs(10)) else { break };
        bytes += s.payload().len() as u64;
        if let Some(b) = decode_sample::<TransitionBatch>(&s, &drops) {
            if b.seq != next {
                out_of_order += 1;
            }
            next = b.seq + 1;
            got += 1;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    sender.join().expect("sender thread")?;
    println!(
        "transitions actor→learner: {batches} batches of {steps_per_batch} steps ({} B each): received {got}, lost {}, out of order {out_of_order}, bad {}",
        payload.len(),
        batches - got,
        drops.total()
    );
    println!(
        "  {:.0} batches/s, {:.0} transitions/s, {:.1} MB/s",
        got as f64 / secs,
        (got * steps_per_batch as u64) as f64 / secs,
        bytes as f64 / secs / 1e6
    );
    ensure!(got == batches, "{} batches lost", batches - got);

    // Policy broadcast: learner → actor, ring of one on the actor's side as in a run.
    for (label, hidden, obs, act) in
        [("quick (2×256, cheetah)", 256usize, 17usize, 6usize), ("paper (2×1024, quadruped)", 1024, 78, 12)]
    {
        let params = obs * hidden + hidden + hidden * hidden + hidden + hidden * 2 * act + 2 * act;
        let weights = vec![0u8; params * 4];
        let ring = latest_subscriber(&actor, keys.policy())?;
        let ppub = data_publisher(&learner, keys.policy())?;
        std::thread::sleep(Duration::from_millis(300));
        let mut lat = Vec::new();
        for version in 0..50u64 {
            let u = PolicyUpdate { version, step: 0, weights: weights.clone() };
            let t = Instant::now();
            put(&ppub, &u)?;
            let s = ring.recv().map_err(|e| anyhow::anyhow!("policy subscription: {e}"))?;
            let got: PolicyUpdate = decode(&s.payload().to_bytes())?;
            ensure!(got.version == version, "policy {version} overtaken");
            lat.push(t.elapsed().as_secs_f64() * 1e3);
            std::thread::sleep(Duration::from_millis(10));
        }
        println!(
            "policy broadcast {label}, {:.2} MB: latency put→decoded median {:.2} ms, p95 {:.2} ms",
            (params * 4) as f64 / 1e6,
            quantile(&mut lat.clone(), 0.5),
            quantile(&mut lat, 0.95)
        );
    }
    Ok(())
}

/// Answers joins of run `run` with unlimited credit and publishes a quick-size cheetah-run
/// policy (2×256) every second, so actors pay for their policy forward as in a run; counts
/// transitions for `seconds` after `warmup`, prints env steps/s, then tells the actors to stop.
pub fn actor_sink(run: &str, listen: &str, warmup: f64, seconds: f64) -> Result<()> {
    let sac_cfg = reed_learner::sac::SacConfig { hidden_dim: 256, ..reed_learner::sac::SacConfig::dmc(17, 6, 1e-3) };
    let weights = reed_learner::sac::Sac::new(sac_cfg, tch::Device::Cpu).actor_weights();
    let mut last_policy: Option<Instant> = None;
    let session = TransportConfig { listen: vec![listen.to_string()], ..Default::default() }.open()?;
    let keys = RunKeys::new(run)?;
    let joins = fifo_subscriber(&session, keys.all_joins(), 64)?;
    let data = fifo_subscriber(&session, keys.all_transitions(), 4096)?;
    let policy = data_publisher(&session, keys.policy())?;
    let drops = DropCounter::default();
    let mut actors: Vec<(String, u64)> = Vec::new();
    let start = Instant::now();
    let (mut counting, mut steps) = (None::<Instant>, 0u64);
    loop {
        while let Ok(Some(s)) = joins.try_recv() {
            if let Some(j) = decode_sample::<Join>(&s, &drops) {
                put(
                    &data_publisher(&session, keys.pace(&j.actor)?)?,
                    &Pace::grant(&j.actor, j.incarnation, u64::MAX, 0),
                )?;
                if !actors.contains(&(j.actor.clone(), j.incarnation)) {
                    actors.push((j.actor, j.incarnation));
                }
            }
        }
        if last_policy.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
            put(&policy, &PolicyUpdate { version: 1 + start.elapsed().as_secs(), step: 0, weights: weights.clone() })?;
            last_policy = Some(Instant::now());
        }
        if let Ok(Some(s)) = data.recv_timeout(Duration::from_millis(10))
            && let Some(b) = decode_sample::<TransitionBatch>(&s, &drops)
            && counting.is_some()
        {
            steps += b.len() as u64;
        }
        let t = start.elapsed().as_secs_f64();
        if counting.is_none() && t >= warmup {
            counting = Some(Instant::now());
        }
        if let Some(c) = counting
            && c.elapsed().as_secs_f64() >= seconds
        {
            let rate = steps as f64 / c.elapsed().as_secs_f64();
            println!("{} actors: {rate:.0} env steps/s", actors.len());
            for (a, inc) in &actors {
                put(&data_publisher(&session, keys.pace(a)?)?, &Pace::finish(a, *inc, 0))?;
            }
            std::thread::sleep(Duration::from_millis(300));
            return Ok(());
        }
    }
}
