//! How a process joins the zenoh network, as a run config says it (`[transport]`): plain
//! data here, so a crate that reads configs builds no zenoh. `reed-net` turns it into a
//! zenoh config and opens the session (`reed_net::session::Zenoh`).

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    #[default]
    Peer,
    Client,
    Router,
}

/// How a process joins the zenoh network (`[transport]` in a run config; each binary can
/// override it with `--listen`, `--connect`, `--mode` and `--zenoh-config`). What is absent
/// here comes from the `zenoh_config` file if one is given, else from reed's defaults: peer
/// mode, no multicast scouting, `wait_before_close` of ten minutes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportConfig {
    /// peer (default: sessions reach each other directly) or client (through a zenoh router).
    pub mode: Option<Mode>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to (the learner, or a router).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Find peers on the LAN by multicast (default: off; endpoints are given).
    pub multicast_scouting: Option<bool>,
    /// A zenoh JSON5 config file applied first (TLS certificates, user/password auth; see
    /// `deploy/multihost/`); the keys above override it.
    pub zenoh_config: Option<String>,
    /// Microseconds a `Block` publisher waits on a stalled link before zenoh closes it.
    pub wait_before_close_us: Option<u64>,
}
