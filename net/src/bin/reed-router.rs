//! `reed-router`: the zenoh router of a multi-host run (deploy/multihost/README.md). It links
//! neither libtorch nor MuJoCo, so a router host needs no set-up but a build of its crate
//! (`cargo build --release -p reed-net`).

#![forbid(unsafe_code)]

use anyhow::Result;
use clap::Parser;
use reed_net::session::Zenoh as _;

/// A zenoh router for multi-host runs: serves until stopped.
#[derive(Parser)]
#[command(name = "reed-router", version, about)]
struct Cli {
    #[command(flatten)]
    transport: reed_net::session::TransportArgs,
}

fn main() -> std::process::ExitCode {
    reed_common::cli::exit(try_main())
}

fn try_main() -> Result<()> {
    let cli = Cli::parse();
    reed_common::init_logging();
    let mut t = cli.transport.apply(&Default::default())?;
    t.mode.get_or_insert(reed_common::transport::Mode::Router);
    let session = t.open()?;
    eprintln!("router {} up; Ctrl-C stops it", session.zid());
    loop {
        std::thread::park();
    }
}
