//! Checks that `deploy/setup.sh` has run, embeds the dm_control XMLs' location, and puts an
//! rpath to libmujoco on this crate's tests (dependents read `DEP_REED_MUJOCO_LIBDIR`).
use std::path::PathBuf;

const SUITE_FILES: &[&str] =
    &["walker.xml", "cheetah.xml", "quadruped.xml", "common/materials.xml", "common/skybox.xml", "common/visual.xml"];

/// The two Meta-World models' files (`deploy/setup.sh` extracts them from the metaworld wheel).
const METAWORLD_FILES: &[&str] = &[
    "sawyer_xyz/sawyer_button_press.xml",
    "sawyer_xyz/sawyer_table_with_hole.xml",
    "scene/basic_scene.xml",
    "objects/meshes/xyz_base/pedestal.stl",
    "textures/wood4.png",
];

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=REED_THIRD_PARTY");
    let missing = |what: &str| -> ! {
        panic!(
            "\n\n  reed-envs: {what} is missing.\n  Run `deploy/setup.sh` from the repository root \
             (it fetches MuJoCo 3.17.0, the dm_control 1.0.50 XMLs and the metaworld 3.1.1 models from PyPI), then build again.\n\n"
        )
    };
    let lib_dir = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| missing("MUJOCO_DYNAMIC_LINK_DIR (set by .cargo/config.toml)"));
    if !lib_dir.join("libmujoco.so").exists() {
        missing(&format!("{}/libmujoco.so", lib_dir.display()));
    }
    let third_party = std::env::var("REED_THIRD_PARTY")
        .map(PathBuf::from)
        .unwrap_or_else(|_| missing("REED_THIRD_PARTY (set by .cargo/config.toml)"));
    let suite = third_party.join("dm_control/suite");
    for f in SUITE_FILES {
        let p = suite.join(f);
        if !p.is_file() {
            missing(&p.display().to_string());
        }
        println!("cargo::rerun-if-changed={}", p.display());
    }
    println!("cargo::rustc-env=REED_DMC_SUITE_DIR={}", suite.display());
    let metaworld = third_party.join("metaworld/assets");
    for f in METAWORLD_FILES {
        let p = metaworld.join(f);
        if !p.is_file() {
            missing(&p.display().to_string());
        }
        println!("cargo::rerun-if-changed={}", p.display());
    }
    println!("cargo::rustc-env=REED_METAWORLD_DIR={}", metaworld.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());
    println!("cargo::metadata=libdir={}", lib_dir.display());
}
