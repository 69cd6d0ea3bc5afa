//! Mutation fuzzing of decoders on a time budget, for the fuzz tests of every crate (wire
//! messages, configs, label logs, checkpoints, the labelling page's JSON).
//!
//! A [`Fuzzer`] starts from valid inputs (its seeds) and hands out mutations of them — bit
//! flips, interesting bytes (bincode's varint markers, 0, 0xff), insertions, deletions,
//! truncations, duplicated and spliced ranges, tokens of the format — until its budget is
//! spent: `REED_FUZZ_S` seconds per target (2 by default; `deploy/test.sh` sets more). The
//! seed of its RNG is `REED_FUZZ_SEED` (printed, so a failure can be replayed).

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The budget of one fuzz target.
pub fn budget() -> Duration {
    let s =
        std::env::var("REED_FUZZ_S").ok().and_then(|s| s.parse::<f64>().ok()).filter(|s| s.is_finite() && *s >= 0.0);
    Duration::from_secs_f64(s.unwrap_or(2.0))
}

pub struct Fuzzer {
    name: String,
    rng: ChaCha8Rng,
    seeds: Vec<Vec<u8>>,
    tokens: Vec<Vec<u8>>,
    deadline: Instant,
    started: Instant,
    seed: u64,
    /// Inputs handed out so far.
    pub runs: u64,
}

impl Fuzzer {
    /// A fuzzer named `name` (for its report) mutating `seeds`.
    pub fn new(name: &str, seeds: Vec<Vec<u8>>) -> Fuzzer {
        assert!(!seeds.is_empty(), "a fuzzer needs a valid input to start from");
        let seed = std::env::var("REED_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(rand::random);
        let now = Instant::now();
        Fuzzer {
            name: name.to_string(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            seeds,
            tokens: Vec::new(),
            deadline: now + budget(),
            started: now,
            seed,
            runs: 0,
        }
    }

    /// Words of a text format to insert (`"="`, `"[sac]"`, `"nan"`, `"1e300"`, ...).
    pub fn with_tokens(mut self, tokens: &[&str]) -> Fuzzer {
        self.tokens = tokens.iter().map(|t| t.as_bytes().to_vec()).collect();
        self
    }

    /// The next input, or `None` when the budget is spent. Every 16th is a seed as it is.
    pub fn next_input(&mut self) -> Option<Vec<u8>> {
        if Instant::now() >= self.deadline && self.runs > 0 {
            eprintln!(
                "fuzz {}: {} inputs in {:.1} s (REED_FUZZ_SEED={})",
                self.name,
                self.runs,
                self.started.elapsed().as_secs_f64(),
                self.seed
            );
            return None;
        }
        self.runs += 1;
        let mut x = self.seeds[self.rng.random_range(0..self.seeds.len())].clone();
        if self.runs.is_multiple_of(16) {
            return Some(x);
        }
        for _ in 0..self.rng.random_range(1..=4) {
            self.mutate(&mut x);
        }
        Some(x)
    }

    /// Says which seed and input broke a target (call it in the panic message).
    pub fn replay_hint(&self) -> String {
        format!("fuzz {}: input {} with REED_FUZZ_SEED={}", self.name, self.runs, self.seed)
    }

    fn mutate(&mut self, x: &mut Vec<u8>) {
        let r = &mut self.rng;
        let at = |r: &mut ChaCha8Rng, x: &Vec<u8>| if x.is_empty() { 0 } else { r.random_range(0..x.len()) };
        match r.random_range(0..9) {
            0 if !x.is_empty() => {
                let i = at(r, x);
                x[i] ^= 1 << r.random_range(0..8);
            }
            1 if !x.is_empty() => {
                // bincode's varint markers (u16/u32/u64/u128 follow), and the extremes.
                const INTERESTING: [u8; 8] = [0, 1, 0x7f, 0x80, 0xfb, 0xfc, 0xfd, 0xff];
                let i = at(r, x);
                x[i] = INTERESTING[r.random_range(0..INTERESTING.len())];
            }
            2 => {
                let i = at(r, x);
                let n = r.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| r.random()).collect();
                x.splice(i..i, bytes);
            }
            3 if !x.is_empty() => {
                let i = at(r, x);
                let n = r.random_range(1..=(x.len() - i).min(64));
                x.drain(i..i + n);
            }
            4 => {
                let n = r.random_range(0..=x.len());
                x.truncate(n);
            }
            5 if !x.is_empty() => {
                let i = at(r, x);
                let n = r.random_range(1..=(x.len() - i).min(256));
                let chunk = x[i..i + n].to_vec();
                let j = at(r, x);
                x.splice(j..j, chunk);
            }
            6 => {
                let other = &self.seeds[r.random_range(0..self.seeds.len())];
                let (i, j) = (at(r, x), if other.is_empty() { 0 } else { r.random_range(0..other.len()) });
                x.truncate(i);
                x.extend_from_slice(&other[j..]);
            }
            7 if !self.tokens.is_empty() => {
                let t = self.tokens[r.random_range(0..self.tokens.len())].clone();
                let i = at(r, x);
                x.splice(i..i, t);
            }
            _ if !x.is_empty() => {
                // A huge length: a u64 varint of all ones where a length may be.
                let i = at(r, x);
                x.splice(i..i, [0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
            }
            _ => x.push(r.random()),
        }
    }
}
