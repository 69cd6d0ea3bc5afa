//! deploy/multihost/ as the README tells it: certificates from make_certs.sh, a
//! `reed-learner router` with TLS, a credentials file and its access control, clients with
//! client.json5. Data flows between clients that log in, each role publishes only its own
//! keys, and a wrong password, the example password and plain tcp are refused.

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
    std::fs::write(dir.join("credentials.txt"), "learner:s3cret-l\nactor:s3cret-a\n").unwrap();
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
    let client_cfg = |name: &str, user: &str, password: &str| {
        let p = rewrite(
            "client.json5",
            &dir,
            &[
                ("deploy/multihost/certs/ca.pem", c("ca.pem")),
                ("\"change-me\"", format!("\"{password}\"")),
                ("user: \"actor\"", format!("user: \"{user}\"")),
            ],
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

    // The learner's and an actor's hosts log in; data flows both ways through the router.
    let learner = client_cfg("learner.json5", "learner", "s3cret-l").open().expect("the learner logs in");
    let actor = client_cfg("actor.json5", "actor", "s3cret-a").open().expect("an actor logs in");
    let at_actor = actor.declare_subscriber("reed/mh/policy").wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    learner.put("reed/mh/policy", b"weights".to_vec()).wait().unwrap();
    let got = at_actor.recv_timeout(Duration::from_secs(10)).unwrap().expect("the policy arrives through the router");
    assert_eq!(got.payload().to_bytes().as_ref(), b"weights");
    // The router's access control: an actor may put transitions, not a policy or labels.
    let at_learner = learner.declare_subscriber("reed/mh/**").wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    actor.put("reed/mh/policy", b"forged".to_vec()).wait().unwrap();
    actor.put("reed/mh/teacher/labels", b"forged".to_vec()).wait().unwrap();
    actor.put("reed/mh/transitions/a0", b"over tls".to_vec()).wait().unwrap();
    let got = at_learner.recv_timeout(Duration::from_secs(10)).unwrap().expect("the transitions arrive");
    assert_eq!(
        (got.key_expr().as_str(), got.payload().to_bytes().as_ref()),
        ("reed/mh/transitions/a0", &b"over tls"[..])
    );
    assert!(at_learner.recv_timeout(Duration::from_secs(2)).unwrap().is_none(), "nothing forged got through");
    let err = client_cfg("example.json5", "actor", "change-me").open().map(|_| ()).expect_err("the example password");
    assert!(err.to_string().contains("example"), "{err}");

    let bad = client_cfg("bad.json5", "actor", "wrong");
    assert!(bad.open().is_err(), "a wrong password is refused");
    let plain = TransportConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        mode: Some(reed_common::session::Mode::Client),
        ..Default::default()
    };
    assert!(plain.open().is_err(), "plain tcp to the TLS port is refused");
}
