//! The one place a zenoh session is opened, and the publishing/subscribing rules every role
//! follows.
//!
//! Rules (DESIGN.md §2, measured on loopback): data goes out with congestion control `Block`
//! (`Drop`, the default, loses messages while `put()` returns Ok); a subscriber that stalls
//! longer than `wait_before_close` gets its link closed, so it is raised to ten minutes —
//! longer than any REED update or checkpoint; transitions arrive through a FIFO channel that
//! absorbs bursts; the actor's policy subscription is a ring of one (only the newest matters).
//! Multicast scouting is off: endpoints are explicit.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use reed_common::transport::{Mode, TransportConfig};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::wire::{Message, WireError, decode, encode};

pub use zenoh::Session;

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("transport config `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("opening the zenoh session: {0}")]
    Open(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> SessionError {
    SessionError::Zenoh(e.to_string())
}

/// `wait_before_close` when neither the config nor its zenoh file sets it: ten minutes.
const WAIT_BEFORE_CLOSE_US: u64 = 600_000_000;

/// A [`TransportConfig`] as zenoh takes it: its config, the user it logs in as, whether it
/// refuses strangers, and the session it opens.
pub trait Zenoh {
    /// The user this transport logs in as (`transport/auth/usrpwd/user` of its zenoh config
    /// file), if any.
    fn user(&self) -> Result<Option<String>, SessionError>;
    /// Whether a session of this transport refuses strangers: in client mode (connecting to
    /// a router, which does the checking) it logs in with a password or a client
    /// certificate; otherwise (it listens) it accepts only the users of a dictionary and has
    /// access control on (`reed-learner credentials` writes such a config).
    fn secured(&self) -> Result<bool, SessionError>;
    /// The zenoh config: its file's (if any), with this transport's keys and reed's rules over it.
    fn zenoh(&self) -> Result<zenoh::Config, SessionError>;
    fn open(&self) -> Result<Session, SessionError>;
}

impl Zenoh for TransportConfig {
    fn user(&self) -> Result<Option<String>, SessionError> {
        let c = self.zenoh()?;
        Ok(c.get_json("transport/auth/usrpwd/user")
            .ok()
            .map(|u| u.trim_matches('"').to_string())
            .filter(|u| u != "null"))
    }

    fn secured(&self) -> Result<bool, SessionError> {
        let c = self.zenoh()?;
        let is = |key: &str, want: &str| c.get_json(key).is_ok_and(|v| v.trim_matches('"') == want);
        let set = |key: &str| c.get_json(key).is_ok_and(|v| v != "null");
        Ok(if is("mode", "client") {
            set("transport/auth/usrpwd/password") || is("transport/link/tls/enable_mtls", "true")
        } else {
            set("transport/auth/usrpwd/dictionary_file") && is("access_control/enabled", "true")
        })
    }

    fn zenoh(&self) -> Result<zenoh::Config, SessionError> {
        let file = self.zenoh_config.is_some();
        let mut c = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| SessionError::Config { field: "zenoh_config", reason: format!("{path}: {e}") })?,
            None => zenoh::Config::default(),
        };
        let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
        let set = |c: &mut zenoh::Config, field: &'static str, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| SessionError::Config { field, reason: e.to_string() })
        };
        let mode = match (self.mode, file) {
            (Some(m), _) => Some(m),
            (None, false) => Some(Mode::Peer),
            (None, true) => None,
        };
        if let Some(mode) = mode {
            let m = match mode {
                Mode::Peer => "\"peer\"",
                Mode::Client => "\"client\"",
                Mode::Router => "\"router\"",
            };
            set(&mut c, "mode", "mode", m.to_string())?;
        }
        if !self.listen.is_empty() || !file {
            set(&mut c, "listen", "listen/endpoints", json(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect", "connect/endpoints", json(&self.connect))?;
        }
        if let Some(m) = self.multicast_scouting.or((!file).then_some(false)) {
            set(&mut c, "multicast_scouting", "scouting/multicast/enabled", m.to_string())?;
        }
        if !file {
            // Talk to the endpoints given, not to whoever a peer mentions (docs/trust.md).
            set(&mut c, "connect", "scouting/gossip/autoconnect", "{ router: [], peer: [], client: [] }".into())?;
        }
        // reed sends nothing larger; zenoh's 1 GiB default would let a peer fill memory.
        set(&mut c, "zenoh_config", "transport/link/rx/max_message_size", crate::trust::MAX_MESSAGE_SIZE.to_string())?;
        if c.get_json("transport/auth/usrpwd/password")
            .is_ok_and(|p| p.trim_matches('"') == crate::trust::EXAMPLE_PASSWORD)
        {
            return Err(SessionError::Config {
                field: "zenoh_config",
                reason: format!(
                    "the password is the example's `{}`: set a password of your own (deploy/multihost/README)",
                    crate::trust::EXAMPLE_PASSWORD
                ),
            });
        }
        if let Ok(users) = c.get_json("transport/auth/usrpwd/dictionary_file") {
            let path = users.trim_matches('"');
            if path != "null" {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| SessionError::Config { field: "zenoh_config", reason: format!("{path}: {e}") })?;
                let example = format!(":{}", crate::trust::EXAMPLE_PASSWORD);
                if let Some(user) = text.lines().find(|l| l.trim_end().ends_with(&example)) {
                    return Err(SessionError::Config {
                        field: "zenoh_config",
                        reason: format!(
                            "{path}: `{}` has the example's password: give every user a password of its own",
                            user.split(':').next().unwrap_or("")
                        ),
                    });
                }
            }
        }
        if let Some(w) = self.wait_before_close_us.or((!file).then_some(WAIT_BEFORE_CLOSE_US)) {
            set(
                &mut c,
                "wait_before_close_us",
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                w.to_string(),
            )?;
        }
        Ok(c)
    }

    fn open(&self) -> Result<Session, SessionError> {
        zenoh::open(self.zenoh()?).wait().map_err(|e| SessionError::Open(e.to_string()))
    }
}

/// The transport flags every binary takes; they override the run config's `[transport]`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TransportArgs {
    /// Endpoint(s) to listen on, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint(s) to connect to (the learner, or a router), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// peer (default), client or router.
    #[arg(long)]
    pub mode: Option<String>,
    /// A zenoh JSON5 config (TLS, user/password auth); see deploy/multihost/.
    #[arg(long)]
    pub zenoh_config: Option<String>,
}

impl TransportArgs {
    pub fn apply(&self, base: &TransportConfig) -> Result<TransportConfig, SessionError> {
        let mut t = base.clone();
        if !self.listen.is_empty() {
            t.listen = self.listen.clone();
        }
        if !self.connect.is_empty() {
            t.connect = self.connect.clone();
        }
        if let Some(m) = &self.mode {
            t.mode = Some(match m.as_str() {
                "peer" => Mode::Peer,
                "client" => Mode::Client,
                "router" => Mode::Router,
                other => {
                    return Err(SessionError::Config {
                        field: "mode",
                        reason: format!("`{other}` is not peer, client or router"),
                    });
                }
            });
        }
        if self.zenoh_config.is_some() {
            t.zenoh_config = self.zenoh_config.clone();
        }
        Ok(t)
    }
}

/// Messages dropped on receipt, by key and kind; each (key, kind) is logged once.
#[derive(Debug, Default)]
pub struct DropCounter {
    counts: Mutex<BTreeMap<(String, &'static str), u64>>,
    total: AtomicU64,
}

impl DropCounter {
    /// Counts a dropped message under (key, kind), logging the first of each (key, kind): a
    /// forged join and a forged evaluation are two problems, and the first logged must not
    /// hide the second. Keys past [`DropCounter::MAX_KEYS`] are counted under `"other keys"`:
    /// a peer putting garbage on ever new keys neither floods the log nor grows the table.
    pub fn record(&self, key: &str, err: &WireError) {
        self.total.fetch_add(1, Ordering::Relaxed);
        let mut c = self.counts.lock().expect("no panics while counting");
        let key = if c.len() < Self::MAX_KEYS || c.contains_key(&(key.to_string(), err.kind())) {
            key.to_string()
        } else {
            "other keys".to_string()
        };
        if !c.contains_key(&(key.clone(), err.kind())) {
            tracing::warn!(
                key,
                kind = err.kind(),
                "dropping a bad message: {err} (further drops of this kind on this key are counted, not logged)"
            );
        }
        *c.entry((key, err.kind())).or_insert(0) += 1;
    }

    /// Distinct (key, kind) counters kept.
    pub const MAX_KEYS: usize = 64;
    pub fn total(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }
    /// `"key kind=n, ..."`, for summaries.
    pub fn summary(&self) -> BTreeMap<String, u64> {
        let c = self.counts.lock().expect("no panics while counting");
        c.iter().map(|((k, kind), n)| (format!("{k} {kind}"), *n)).collect()
    }
}

/// Decodes a sample's payload, counting it in `drops` if it is bad.
pub fn decode_sample<M: Message>(sample: &zenoh::sample::Sample, drops: &DropCounter) -> Option<M> {
    let bytes = sample.payload().to_bytes();
    match decode::<M>(&bytes) {
        Ok(m) => Some(m),
        Err(e) => {
            drops.record(sample.key_expr().as_str(), &e);
            None
        }
    }
}

/// A blocking publisher (zenoh's default reliability is reliable): nothing is dropped under congestion.
pub fn data_publisher(session: &Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>, SessionError> {
    session.declare_publisher(key).congestion_control(CongestionControl::Block).wait().map_err(zerr)
}

/// A publisher for what the learner sends its actors and teachers, each message resent or
/// superseded if lost (paces: an actor out of credit joins again; policies: the next one;
/// evaluation requests and queries: retried on a timeout): zenoh drops it under congestion
/// instead of waiting. A `Block` message to a host whose link is dead fills that host's
/// queue at the router, which then stops reading the sender until the dead host's lease
/// runs out — long enough for the sender's own lease there to expire, and the run stalls
/// (measured across namespace hosts, deploy/multihost/README.md §5). `priority` keeps small
/// control messages ahead of policies on the same link.
pub fn control_publisher(
    session: &Session,
    key: String,
    priority: zenoh::qos::Priority,
) -> Result<zenoh::pubsub::Publisher<'static>, SessionError> {
    session.declare_publisher(key).congestion_control(CongestionControl::Drop).priority(priority).wait().map_err(zerr)
}

pub fn put<M: Message>(publisher: &zenoh::pubsub::Publisher<'_>, msg: &M) -> Result<(), SessionError> {
    publisher.put(encode(msg)).wait().map_err(zerr)
}

/// A FIFO subscription of `capacity` samples (when full, zenoh's receive path waits, which
/// pushes back on `Block` publishers instead of losing data).
pub fn fifo_subscriber(
    session: &Session,
    key: String,
    capacity: usize,
) -> Result<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>, SessionError> {
    session.declare_subscriber(key).with(zenoh::handlers::FifoChannel::new(capacity)).wait().map_err(zerr)
}

/// Liveliness tokens under `key` as they appear (`Put`) and go (`Delete`), those already up
/// included, queued FIFO.
pub fn liveliness_subscriber(
    session: &Session,
    key: String,
    capacity: usize,
) -> Result<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>, SessionError> {
    session
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .with(zenoh::handlers::FifoChannel::new(capacity))
        .wait()
        .map_err(zerr)
}

/// A subscription that keeps only the newest sample.
pub fn latest_subscriber(
    session: &Session,
    key: String,
) -> Result<zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>, SessionError> {
    session.declare_subscriber(key).with(zenoh::handlers::RingChannel::new(1)).wait().map_err(zerr)
}

/// Announces this process under `key` for as long as the token lives.
pub fn liveliness_token(session: &Session, key: String) -> Result<zenoh::liveliness::LivelinessToken, SessionError> {
    session.liveliness().declare_token(key).wait().map_err(zerr)
}

#[cfg(test)]
mod tests {
    #[test]
    fn garbage_on_ever_new_keys_is_counted_in_a_bounded_table() {
        let d = DropCounter::default();
        for i in 0..5000 {
            d.record(&format!("reed/x/transitions/g{i}"), &WireError::Truncated(1));
        }
        assert_eq!(d.total(), 5000);
        let s = d.summary();
        assert!(s.len() <= DropCounter::MAX_KEYS + 1, "{} counters", s.len());
        assert_eq!(s.values().sum::<u64>(), 5000);
        assert_eq!(s["other keys truncated"], 5000 - DropCounter::MAX_KEYS as u64);
    }

    use super::*;

    #[test]
    fn config_sets_the_rules() {
        let t = TransportConfig { listen: vec!["tcp/127.0.0.1:0".into()], ..Default::default() };
        let c = t.zenoh().unwrap();
        let get = |k: &str| c.get_json(k).unwrap();
        assert_eq!(get("mode"), "\"peer\"");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("transport/link/tx/queue/congestion_control/block/wait_before_close"), "600000000");
        assert!(get("listen/endpoints").contains("tcp/127.0.0.1:0"), "{}", get("listen/endpoints"));
    }

    #[test]
    fn a_zenoh_config_file_keeps_what_the_flags_do_not_set() {
        let f = std::env::temp_dir().join(format!("reed-zcfg-{}.json5", std::process::id()));
        std::fs::write(&f, "{ mode: \"client\", scouting: { multicast: { enabled: true } } }").unwrap();
        let t = TransportConfig { zenoh_config: Some(f.display().to_string()), ..Default::default() };
        let c = t.zenoh().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");
        let t = TransportConfig { mode: Some(Mode::Router), ..t };
        assert_eq!(t.zenoh().unwrap().get_json("mode").unwrap(), "\"router\"");
        std::fs::remove_file(f).ok();
    }

    #[test]
    fn a_bad_endpoint_names_the_field() {
        let t = TransportConfig { connect: vec!["not an endpoint".into()], ..Default::default() };
        let err = t.zenoh().unwrap_err().to_string();
        assert!(err.contains("`connect`"), "{err}");
    }
}
