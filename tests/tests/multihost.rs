//! deploy/multihost/ as its README tells it, on loopback: make_certs.sh's CA, certificates,
//! credentials and role configs, a `reed-router` with TLS, mTLS, user/password and
//! access control, clients logging in with their role's config, over either of the router's
//! links (TLS over TCP, QUIC: the same certificates and checks). Data flows between clients
//! that log in, each role publishes only its own keys, and these are refused: a wrong
//! password, the example password, a certificate of another CA, one role's certificate with
//! another's password, plain tcp. Keys and the credentials are 0600.

use reed_net::session::Zenoh as _;
use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;
use std::time::Duration;

use reed_common::transport::TransportConfig;
use reed_tests::{Proc, bin, free_port, make_certs, put_until, rewrite, scratch, wait_until};
use zenoh::Wait;

#[test]
fn tls_mtls_and_credentials_let_the_right_clients_in() {
    the_right_clients_in("tls");
}

#[test]
fn over_quic_the_same_certificates_and_credentials_let_the_same_clients_in() {
    the_right_clients_in("quic");
}

fn the_right_clients_in(link: &str) {
    let dir = scratch(&format!("multihost_{link}"));
    let certs = dir.join("certs");
    make_certs("127.0.0.1", &certs, "a0,a1");
    let mode = |f: &str| std::fs::metadata(certs.join(f)).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode("."), 0o700);
    for secret in
        ["ca-key.pem", "router-key.pem", "actor-a0-key.pem", "credentials.txt", "learner.json5", "actor-a0.json5"]
    {
        assert_eq!(mode(secret), 0o600, "{secret}");
    }
    let users = std::fs::read_to_string(certs.join("credentials.txt")).unwrap();
    assert_eq!(
        users.lines().map(|l| l.split(':').next().unwrap()).collect::<Vec<_>>(),
        ["learner", "teacher", "actor-a0", "actor-a1"]
    );
    assert!(users.lines().all(|l| l.split(':').nth(1).is_some_and(|p| p.len() == 32)), "random passwords");

    let port = free_port();
    let router_cfg = rewrite(
        &certs.join("router.json5"),
        &dir.join("router.json5"),
        &[
            ("tls/0.0.0.0:7447", format!("tls/127.0.0.1:{port}")),
            ("quic/0.0.0.0:7447", format!("quic/127.0.0.1:{port}")),
        ],
    );
    let client = |cfg: PathBuf| TransportConfig {
        zenoh_config: Some(cfg.display().to_string()),
        connect: vec![format!("{link}/127.0.0.1:{port}")],
        ..Default::default()
    };
    let mut router =
        Proc::spawn("router", &bin("reed-router"), &["--zenoh-config".into(), router_cfg.display().to_string()], &dir);
    reed_tests::wait_until("the router to listen", Duration::from_secs(20), || {
        router.log_text().contains(" up;") && std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    assert!(router.running());

    // The learner's and an actor's hosts log in with make_certs.sh's configs; data flows both
    // ways through the router.
    let learner = client(certs.join("learner.json5")).open().expect("the learner logs in");
    let actor = client(certs.join("actor-a0.json5")).open().expect("an actor logs in");
    let at_actor = actor.declare_subscriber("reed/mh/policy").wait().unwrap();
    // Put until it arrives: a put made before the actor's subscription has reached the router
    // (and the learner) goes to no one.
    let mut got = None;
    put_until(
        "the policy to arrive through the router",
        Duration::from_secs(20),
        Duration::from_millis(500),
        || learner.put("reed/mh/policy", b"weights".to_vec()).wait().unwrap(),
        || {
            got = at_actor.try_recv().unwrap();
            got.is_some()
        },
    );
    assert_eq!(got.unwrap().payload().to_bytes().as_ref(), b"weights");
    // The router's access control: an actor may put transitions, not a policy or labels.
    let at_learner = learner.declare_subscriber("reed/mh/**").wait().unwrap();
    // The path up first (the learner's subscription may not have reached the router yet):
    // transitions put until one arrives. Then one round of forgeries and, after them on the
    // same link, a sentinel: once the sentinel arrives, the forgeries had their chance.
    put_until(
        "the transitions to arrive through the router",
        Duration::from_secs(20),
        Duration::from_millis(500),
        || actor.put("reed/mh/transitions/a0", b"over tls".to_vec()).wait().unwrap(),
        || at_learner.try_recv().unwrap().is_some(),
    );
    actor.put("reed/mh/policy", b"forged".to_vec()).wait().unwrap();
    actor.put("reed/mh/teacher/labels", b"forged".to_vec()).wait().unwrap();
    actor.put("reed/mh/transitions/a0", b"sentinel".to_vec()).wait().unwrap();
    let mut got = Vec::new();
    wait_until("the sentinel after the forgeries", Duration::from_secs(20), || {
        while let Some(s) = at_learner.try_recv().unwrap() {
            got.push((s.key_expr().as_str().to_string(), s.payload().to_bytes().to_vec()));
        }
        got.iter().any(|(_, body)| body == b"sentinel")
    });
    for (key, body) in &got {
        assert_eq!(key, "reed/mh/transitions/a0", "nothing forged got through: {:?}", String::from_utf8_lossy(body));
    }
    // Another actor (a1, its own certificate and password) may put only as itself: its puts
    // on a0's keys stop at the router, its own arrive.
    let other_actor = client(certs.join("actor-a1.json5")).open().expect("a1 logs in");
    put_until(
        "a1's own transitions to arrive",
        Duration::from_secs(20),
        Duration::from_millis(500),
        || other_actor.put("reed/mh/transitions/a1", b"a1's own".to_vec()).wait().unwrap(),
        || at_learner.try_recv().unwrap().is_some_and(|s| s.key_expr().as_str() == "reed/mh/transitions/a1"),
    );
    for key in ["transitions/a0", "join/a0", "eval/result/a0"] {
        other_actor.put(format!("reed/mh/{key}"), b"forged by a1".to_vec()).wait().unwrap();
    }
    other_actor.put("reed/mh/transitions/a1", b"a1's sentinel".to_vec()).wait().unwrap();
    let mut got = Vec::new();
    wait_until("a1's sentinel after its forgeries", Duration::from_secs(20), || {
        while let Some(s) = at_learner.try_recv().unwrap() {
            got.push((s.key_expr().as_str().to_string(), s.payload().to_bytes().to_vec()));
        }
        got.iter().any(|(_, body)| body == b"a1's sentinel")
    });
    for (key, body) in &got {
        assert!(
            key == "reed/mh/transitions/a1" || key == "reed/mh/transitions/a0" && body == b"over tls",
            "a1 put on {key}: {:?}",
            String::from_utf8_lossy(body)
        );
    }
    drop(other_actor);

    // The actor's certificate and key with the learner's password: logged in (both are the
    // run's), but it is no role's subject, so the router lets it publish nothing.
    let learner_pw = users.lines().find_map(|l| l.strip_prefix("learner:")).unwrap().to_string();
    let actor_pw = users.lines().find_map(|l| l.strip_prefix("actor-a0:")).unwrap().to_string();
    let mixed = rewrite(
        &certs.join("actor-a0.json5"),
        &dir.join("mixed.json5"),
        &[
            (&format!("\"{actor_pw}\""), format!("\"{learner_pw}\"")),
            ("user: \"actor-a0\"", "user: \"learner\"".into()),
        ],
    );
    // Kept open through the window below, so its puts have left when nothing is seen.
    let _mixed = client(mixed).open().ok().inspect(|mixed| {
        std::thread::sleep(Duration::from_millis(500));
        mixed.put("reed/mh/policy", b"forged by a mixed login".to_vec()).wait().unwrap();
        mixed.put("reed/mh/transitions/a0", b"forged by a mixed login".to_vec()).wait().unwrap();
    });
    // Only a late resend of the actor's own transitions may still arrive.
    let end = std::time::Instant::now() + Duration::from_secs(2);
    while let Some(s) = at_learner.recv_timeout(end.saturating_duration_since(std::time::Instant::now())).unwrap() {
        let (key, body) = (s.key_expr().as_str().to_string(), s.payload().to_bytes().to_vec());
        assert_eq!(
            (key.as_str(), &body[..]),
            ("reed/mh/transitions/a0", &b"over tls"[..]),
            "nothing forged got through"
        );
    }

    let refused = |name: &str, replace: &[(&str, String)]| {
        let cfg = rewrite(&certs.join("actor-a0.json5"), &dir.join(name), replace);
        client(cfg).open().map(|_| ()).expect_err(name)
    };
    let err = refused("example.json5", &[(&format!("\"{actor_pw}\""), "\"change-me\"".into())]);
    assert!(err.to_string().contains("example"), "{err}");
    refused("wrong-password.json5", &[(&format!("\"{actor_pw}\""), "\"wrong\"".into())]);
    // A client certificate of another CA (the router's CA is trusted, the password right).
    let other = dir.join("other-ca");
    make_certs("127.0.0.1", &other, "a0");
    refused(
        "other-ca.json5",
        &[
            (&certs.join("actor-a0.pem").display().to_string(), other.join("actor-a0.pem").display().to_string()),
            (
                &certs.join("actor-a0-key.pem").display().to_string(),
                other.join("actor-a0-key.pem").display().to_string(),
            ),
        ],
    );
    // A router of another CA is not trusted by the client.
    refused(
        "other-router.json5",
        &[(&certs.join("ca.pem").display().to_string(), other.join("ca.pem").display().to_string())],
    );
    let plain = TransportConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        mode: Some(reed_common::transport::Mode::Client),
        ..Default::default()
    };
    assert!(plain.open().is_err(), "plain tcp to the TLS port is refused");
    assert!(router.running(), "the router outlives every refusal");
}
