//! Integration tests live in `tests/`: they run reed's real scripts and binaries as separate processes.
