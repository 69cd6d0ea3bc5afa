//! What every reed process shares: wire types, key expressions, run configuration.
//!
//! Only the key layout lives here so far; the message types arrive with the distributed
//! runtime. Everything that crosses a process boundary is defined in this crate alone.

pub mod keys;

/// Version of the wire protocol; every message carries it and a mismatch is rejected.
pub const PROTOCOL_VERSION: u16 = 1;
