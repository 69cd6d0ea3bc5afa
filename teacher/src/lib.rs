//! Teachers answer segment-pair queries with preference labels. The teacher sees only
//! segments (their per-step true rewards), never the learner's internals.
//!
//! [`ScriptedTeacher`] implements B-Pref's simulated teachers (Lee et al., 2021,
//! `reward_model.get_label`): oracle, mistake, noisy, skip, myopic and equal. [`human`]
//! serves a labelling page and answers with the labels people give.

#![forbid(unsafe_code)]

pub mod human;
mod scripted;
pub mod service;

pub use reed_common::TeacherKind;
pub use scripted::{BPrefParams, ScriptedTeacher, TeacherError, TeacherParams, Thresholds};
