//! deploy/multihost/ as the README tells it: certificates from make_certs.sh, a
//! `reed-learner router` with TLS and a credentials file, clients with client.json5. Data
//! flows between clients that log in, and a wrong password is refused.

use std::time::Duration;

use reed_common::session::TransportConfig;
use reed_tests::{Proc, bin, free_port, root, scratch};
use zenoh::Wait;

fn rewrite(file: &str, dir: &std::path::Path, replace: &[(&str, String)]) -> std::path::PathBuf {
    let mut text = std::fs::read_to_string(root().join("deploy/multihost").join(file)).unwrap();
    for (from, to) in replace {
        assert!(text.contains(from), "{file} has no `{from}`");
        text = text.replace(from, to);
    }
    let out = dir.join(file);
    std::fs::write(&out, text).unwrap();
    out
}

#[test]
fn tls_and_credentials_let_the_right_clients_in() {
    let dir = scratch("multihost");
    let certs = dir.join("certs");
    let made = std::process::Command::new("bash")
        .arg(root().join("deploy/multihost/make_certs.sh"))
        .args(["127.0.0.1", certs.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(made.status.success(), "make_certs.sh: {}", String::from_utf8_lossy(&made.stderr));
    std::fs::write(dir.join("credentials.txt"), "reed:s3cret\n").unwrap();
    let port = free_port();
    let c = |p: &str| certs.join(p).display().to_string();
    let router_cfg = rewrite(
        "router.json5",
        &dir,
        &[
            ("tls/0.0.0.0:7447", format!("tls/127.0.0.1:{port}")),
            ("deploy/multihost/certs/router.pem", c("router.pem")),
            ("deploy/multihost/certs/router-key.pem", c("router-key.pem")),
            ("deploy/multihost/credentials.txt", dir.join("credentials.txt").display().to_string()),
        ],
    );
    let client_cfg = |name: &str, password: &str| {
        let p = rewrite(
            "client.json5",
            &dir,
            &[("deploy/multihost/certs/ca.pem", c("ca.pem")), ("\"change-me\"", format!("\"{password}\""))],
        );
        let to = dir.join(name);
        std::fs::rename(p, &to).unwrap();
        TransportConfig {
            zenoh_config: Some(to.display().to_string()),
            connect: vec![format!("tls/127.0.0.1:{port}")],
            ..Default::default()
        }
    };
    let mut router = Proc::spawn(
        "router",
        &bin("reed-learner"),
        &["router".into(), "--zenoh-config".into(), router_cfg.display().to_string()],
        &dir,
    );
    reed_tests::wait_until("the router to listen", Duration::from_secs(20), || {
        router.log_text().contains("router") && std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    assert!(router.running());

    let good = client_cfg("good.json5", "s3cret");
    let sub_session = good.open().expect("a client with the right password joins");
    let sub = sub_session.declare_subscriber("reed/mh/x").wait().unwrap();
    let pub_session = good.open().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    pub_session.put("reed/mh/x", b"over tls".to_vec()).wait().unwrap();
    let got = sub.recv_timeout(Duration::from_secs(10)).unwrap().expect("the sample arrives through the router");
    assert_eq!(got.payload().to_bytes().as_ref(), b"over tls");

    let bad = client_cfg("bad.json5", "wrong");
    assert!(bad.open().is_err(), "a wrong password is refused");
    let plain = TransportConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        mode: Some(reed_common::session::Mode::Client),
        ..Default::default()
    };
    assert!(plain.open().is_err(), "plain tcp to the TLS port is refused");
}
