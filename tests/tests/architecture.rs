//! ARCHITECTURE.md's invariants are checkable: every command in backticks followed by an
//! arrow and its output in backticks is run with bash from the repository root, and the last
//! line it prints must be the output written.

use std::process::Command;

#[test]
fn every_invariant_command_in_architecture_md_prints_what_it_says() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let text = std::fs::read_to_string(format!("{root}/ARCHITECTURE.md")).unwrap();
    let mut checked = 0;
    // (A pair is one `…` span, an arrow, one `…` span; a command may hold no backtick.)
    let mut rest = text.as_str();
    while let Some(arrow) = rest.find("` → `") {
        let before = &rest[..arrow];
        let command = &before[before.rfind('`').expect("a command's opening backtick") + 1..];
        let after = &rest[arrow + "` → `".len()..];
        let want = &after[..after.find('`').expect("an output's closing backtick")];
        let out = Command::new("bash").arg("-c").arg(command).current_dir(root).output().unwrap();
        let got = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            got.trim_end().lines().last().unwrap_or(""),
            want,
            "`{command}` (stderr: {})",
            String::from_utf8_lossy(&out.stderr)
        );
        checked += 1;
        rest = &after[want.len()..];
    }
    assert!(checked >= 9, "{checked} commands found in ARCHITECTURE.md");
}
