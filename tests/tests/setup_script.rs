//! `deploy/setup.sh` as the README promises it: idempotent, and quick when already done.
//! (deploy/test.sh runs it before the tests, so here it finds everything in place.)

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::SystemTime;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn setup(args: &[&str]) -> std::process::Output {
    Command::new("bash").arg(root().join("deploy/setup.sh")).args(args).output().unwrap()
}

fn mtime(p: &Path) -> SystemTime {
    std::fs::symlink_metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).modified().unwrap()
}

#[test]
fn a_second_run_changes_nothing() {
    let first = setup(&[]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let tp = root().join("third_party");
    let lib = tp.join("mujoco/lib/libmujoco.so");
    assert_eq!(std::fs::read_link(&lib).unwrap(), Path::new("libmujoco.so.3.17.0"));
    let files = [
        lib.clone(),
        tp.join("mujoco/lib/libmujoco.so.3.17.0"),
        tp.join("dm_control/suite/walker.xml"),
        tp.join("dm_control/suite/cheetah.xml"),
        tp.join("dm_control/suite/quadruped.xml"),
        tp.join("dm_control/suite/common/materials.xml"),
        tp.join("metaworld/assets/sawyer_xyz/sawyer_button_press.xml"),
        tp.join("metaworld/assets/objects/meshes/xyz_base/pedestal.stl"),
    ];
    let before: Vec<SystemTime> = files.iter().map(|f| mtime(f)).collect();
    let second = setup(&[]);
    assert!(second.status.success());
    assert!(second.stderr.is_empty(), "nothing to do, nothing said: {}", String::from_utf8_lossy(&second.stderr));
    let after: Vec<SystemTime> = files.iter().map(|f| mtime(f)).collect();
    assert_eq!(before, after, "an already set-up tree is left as it is");
}

#[test]
fn an_unknown_argument_is_refused() {
    let out = setup(&["--bogus"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown argument '--bogus'"));
}
