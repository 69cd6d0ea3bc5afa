//! What reads finished runs and drives many of them, without libtorch, MuJoCo or zenoh:
//! learning curves (`curves`), the comparison of methods over seeds (`report`), and the one
//! plotting module both draw with (`plot`). The binaries: `reed-report` (report, plot) and
//! `reed-exp` (experiment matrices of `reed-local` runs).

#![forbid(unsafe_code)]

pub mod curves;
pub mod matrix;
pub mod plot;
pub mod report;
pub mod slurm;
