// Binaries find libmujoco through an rpath, not LD_LIBRARY_PATH (reed-envs exports its dir).
fn main() {
    if let Ok(dir) = std::env::var("DEP_REED_MUJOCO_LIBDIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
