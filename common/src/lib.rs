//! What every reed process shares: wire types, key expressions, run configuration.
//!
//! So far: the key layout, the preference label and the policy forward pass actors use. The message types arrive with the
//! distributed runtime. Everything that crosses a process boundary is defined in this crate.

pub mod config;
pub mod keys;
mod label;
pub mod policy;
pub mod presets;

pub use label::Label;

/// Version of the wire protocol; every message carries it and a mismatch is rejected.
pub const PROTOCOL_VERSION: u16 = 1;
