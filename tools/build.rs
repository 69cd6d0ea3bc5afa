// The plots' font, which `deploy/setup.sh` extracts into third_party/fonts/. Without it (a
// router host that ran no set-up) the crate still builds, and only drawing a plot fails.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(reed_plot_font)");
    println!("cargo::rerun-if-env-changed=REED_THIRD_PARTY");
    let Ok(third_party) = std::env::var("REED_THIRD_PARTY") else { return };
    let font = std::path::Path::new(&third_party).join("fonts/DejaVuSans.ttf");
    println!("cargo::rerun-if-changed={}", font.display());
    if font.is_file() {
        println!("cargo::rustc-cfg=reed_plot_font");
        println!("cargo::rustc-env=REED_PLOT_FONT={}", font.display());
    } else {
        println!("cargo::warning=reed-tools: no {} (deploy/setup.sh fetches it): plots will fail", font.display());
    }
}
