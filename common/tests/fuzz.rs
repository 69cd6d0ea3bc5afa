//! Fuzz targets of `reed-common`'s decoders (each on `REED_FUZZ_S`, see `reed_common::fuzz`):
//! the run config and the label log's torn-tail cut (the wire messages': `net/tests/fuzz.rs`). A target fails if a
//! decoder panics, or accepts an input that does not survive its own round trip.

use reed_common::fuzz::Fuzzer;
use reed_common::{config::RunConfig, presets::Preset};

#[test]
fn the_config_parser_refuses_or_round_trips_what_it_is_given() {
    // Presets of every kind (SAC, PEBBLE, REED, PPO ones), as TOML.
    let all = Preset::all();
    let seeds: Vec<Vec<u8>> = all.iter().step_by(all.len() / 7).map(|p| p.config().to_toml().into_bytes()).collect();
    assert!(seeds.len() >= 7);
    let tokens = [
        "=", "\n", "[sac]", "[pebble]", "[reed]", "nan", "inf", "-1", "1e300", "0", "\"", "[", "]", "{", "}", ",",
        "\"x\"",
    ];
    let mut f = Fuzzer::new("RunConfig", seeds).with_tokens(&tokens);
    let mut accepted = 0;
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        let text = String::from_utf8_lossy(&input).into_owned();
        let parsed =
            std::panic::catch_unwind(|| RunConfig::from_toml(&text)).unwrap_or_else(|_| panic!("{hint}: panicked"));
        if let Ok(c) = parsed {
            accepted += 1;
            assert_eq!(RunConfig::from_toml(&c.to_toml()).as_ref().ok(), Some(&c), "{hint}: no round trip");
        }
    }
    eprintln!("RunConfig: {} inputs, {accepted} accepted", f.runs);
}

#[test]
fn a_label_log_of_any_bytes_is_cut_back_to_whole_lines() {
    let dir = std::env::temp_dir().join(format!("reed-fuzz-label-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("labels.log");
    let line = br#"{"query":0,"step":2000,"pair":0,"episodes":[0,0],"starts":[530,716],"label":"PreferSecond"}"#;
    let seed: Vec<u8> = (0..4).flat_map(|_| line.iter().copied().chain([b'\n'])).collect();
    let mut f = Fuzzer::new("label log tail", vec![seed]);
    while let Some(input) = f.next_input() {
        std::fs::write(&path, &input).unwrap();
        let kept =
            reed_common::label_log::cut_torn_tail(&path, &input).unwrap_or_else(|e| panic!("{}: {e}", f.replay_hint()));
        let after = std::fs::read(&path).unwrap();
        assert_eq!(after.len(), kept, "{}", f.replay_hint());
        assert!(after.is_empty() || after.ends_with(b"\n"), "{}: a torn tail left", f.replay_hint());
        assert_eq!(&input[..kept], &after[..], "{}: only the tail is cut", f.replay_hint());
    }
    std::fs::remove_dir_all(&dir).ok();
}
