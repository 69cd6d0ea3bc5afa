//! reed's networking: the wire messages and their encoding (`wire`), the one way to open a
//! zenoh session and the publishing rules every role follows (`session`), and the trust model
//! of a run's credentials (`trust`). The key layout and the transport's config are
//! `reed-common`'s (plain data); this crate is what links zenoh.

#![forbid(unsafe_code)]

pub mod session;
pub mod trust;
pub mod wire;

/// Version of the wire protocol; every message carries it and a mismatch is rejected.
pub const PROTOCOL_VERSION: u16 = 3;
