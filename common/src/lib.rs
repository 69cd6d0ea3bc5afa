//! What every reed process shares: wire types, key expressions, run configuration.
//!
//! The key layout, the wire messages and their encoding, the one way to open a zenoh session,
//! run configs and presets, the preference label, and the policy forward pass actors use.
//! Everything that crosses a process boundary is defined in this crate.

pub mod config;
pub mod keys;
mod label;
pub mod policy;
pub mod presets;
pub mod session;
pub mod wire;

pub use label::Label;

/// Version of the wire protocol; every message carries it and a mismatch is rejected.
pub const PROTOCOL_VERSION: u16 = 1;
