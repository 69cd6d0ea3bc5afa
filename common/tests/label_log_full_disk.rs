//! A label log on a disk that fills mid-record: the failed append is cut back off, so the log
//! still ends in whole records and the next append starts a line of its own. The file-size
//! limit (`RLIMIT_FSIZE`) stands in for the full disk; it applies to this test binary only,
//! which holds this one test.

use std::io::Write;

#[test]
fn a_write_that_fails_half_way_leaves_only_whole_records() {
    let path = std::env::temp_dir().join(format!("reed-label-log-{}", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&path).unwrap();
    reed_common::label_log::append_durably(&mut log, b"{\"pair\":0}\n").unwrap();
    let whole = std::fs::metadata(&path).unwrap().len();
    // SAFETY: ignoring SIGXFSZ (so a write past the limit fails with EFBIG rather than killing
    // the process) and lowering this process's file-size limit.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
        let lim = libc::rlimit { rlim_cur: whole + 8, rlim_max: libc::RLIM_INFINITY };
        assert_eq!(libc::setrlimit(libc::RLIMIT_FSIZE, &lim), 0);
    }
    let long = format!("{{\"pair\":1,\"pad\":\"{}\"}}\n", "x".repeat(100));
    let err = reed_common::label_log::append_durably(&mut log, long.as_bytes()).expect_err("past the limit");
    assert_eq!(std::fs::metadata(&path).unwrap().len(), whole, "the torn record was cut back ({err})");
    unsafe {
        let lim = libc::rlimit { rlim_cur: libc::RLIM_INFINITY, rlim_max: libc::RLIM_INFINITY };
        libc::setrlimit(libc::RLIMIT_FSIZE, &lim);
    }
    reed_common::label_log::append_durably(&mut log, b"{\"pair\":2}\n").unwrap();
    log.flush().unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text, "{\"pair\":0}\n{\"pair\":2}\n");
    std::fs::remove_file(&path).ok();
}
