//! `reed-bench floor` as docs/benchmarks.md shows it: a workload's row with its products, its
//! floor and their ratio (no timing is asserted: only that the figures are there and sane),
//! and a name that matches no workload refused with the list of names.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_reed-bench");

#[test]
fn a_workload_is_timed_against_the_floor_of_its_own_products() {
    let out = Command::new(BIN).args(["floor", "--repeats", "1", "--only", "SPR step, cheetah"]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let row = stdout.lines().find(|l| l.starts_with("| SPR step, cheetah")).unwrap_or_else(|| panic!("{stdout}"));
    let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
    assert_eq!(cells.len(), 10, "{row}");
    let num =
        |s: &str| s.trim_matches('*').trim_end_matches(" %").parse::<f64>().unwrap_or_else(|e| panic!("{s}: {e}"));
    // Three members' encoders, trunk and heads, forward and backward: dozens of products.
    let products = num(cells[2]);
    assert!(products >= 30.0, "{row}");
    let gflop = num(cells[3]);
    assert!(gflop > 0.0 && gflop < 1.0, "{row}");
    let median = |cell: &str| num(cell.split(" / ").nth(1).unwrap());
    let (step_ms, floor_ms, ratio) = (median(cells[4]), num(cells[5]), median(cells[6]));
    assert!(step_ms > 0.0 && floor_ms > 0.0, "{row}");
    // The step holds its products: it cannot take much less than they take alone.
    assert!(ratio > 0.5 && ratio.is_finite(), "{row}");
    assert!((ratio - step_ms / floor_ms).abs() < 0.02 * ratio, "{row}");
    let outside = num(cells[9]);
    assert!((0.0..100.0).contains(&outside), "{row}");
    assert!(!stdout.contains("| SAC update"), "--only ran another workload: {stdout}");
}

#[test]
fn a_name_that_matches_no_workload_is_refused_with_the_names() {
    let out = Command::new(BIN).args(["floor", "--only", "no such workload"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("names no workload") && stderr.contains("SAC update, quick"), "{stderr}");
}
