//! Who may say what on a run's zenoh network (the trust model, `docs/trust.md`).
//!
//! A run made by `deploy/run_local.sh` gets its own credentials: one zenoh user for the
//! learner, one for the teacher and **one per actor id** (`actor-<id>`), each with a random
//! 128-bit password, in zenoh configs that only the run's owner can read. The learner is the
//! hub: it alone listens, it accepts only those users, and its access control lets each
//! *publish* only its own keys, and each actor *read* only what is addressed to it:
//!
//! | user | may put | may declare a liveliness token | may read |
//! |---|---|---|---|
//! | `actor-<id>` | `transitions/<id>`, `join/<id>`, `eval/result/<id>` | `alive/actor/<id>` | `policy`, `run`, `pace/<id>`, `eval/request/<id>`, `alive/learner/*` |
//! | `teacher` | `teacher/labels` | `alive/teacher/*` | `teacher/query`, `alive/learner/*` |
//!
//! The learner takes a message's sender from the key it came on (`RunKeys::actor_of`), never
//! from its payload: one actor's credentials cannot join, stream or evaluate as another, nor
//! learn another's incarnation. No one but the learner may declare a queryable (so no one
//! else can answer a `policy` query). The learner sends only what each may read. The other
//! processes listen nowhere and connect to no peer they hear of, so they hear only the
//! learner: a forged policy, pace or evaluation request cannot reach an actor, nor a forged
//! query the teacher.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::wire::MAX_PAYLOAD;
use reed_common::keys::{KeyError, RunKeys};

/// The zenoh user of actor `id`.
pub fn actor_user(id: &str) -> String {
    format!("actor-{id}")
}

/// The password the multi-host example ships with; a config holding it is refused.
pub const EXAMPLE_PASSWORD: &str = "change-me";

/// The largest zenoh message a reed process takes in: the largest payload reed sends, and
/// zenoh's framing (zenoh's own default is 1 GiB, all of which a peer could make it buffer).
pub const MAX_MESSAGE_SIZE: usize = MAX_PAYLOAD + (1 << 20);

#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct TrustError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

fn password() -> String {
    format!("{:032x}", rand::random::<u128>())
}

/// Writes a file only its owner can read.
fn private(path: &Path, text: &str) -> Result<(), TrustError> {
    let err = |source| TrustError { path: path.to_path_buf(), source };
    let mut open = std::fs::OpenOptions::new();
    open.write(true).create(true).truncate(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut open, 0o600);
    let mut f = open.open(path).map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)?;
    f.sync_all().map_err(err)
}

/// The zenoh config of `role` with `password`: a peer that does not scout and connects to
/// no peer it hears of (only to the endpoints it is given), logs in with user/password, and takes no
/// message over [`MAX_MESSAGE_SIZE`]. The learner's also holds the users it accepts and the
/// access control.
fn role_config(role: &str, password: &str, users: Option<&Path>, acl: Option<serde_json::Value>) -> serde_json::Value {
    let mut usrpwd = serde_json::json!({ "user": role, "password": password });
    if let Some(u) = users {
        usrpwd["dictionary_file"] = u.display().to_string().into();
    }
    let mut c = serde_json::json!({
        "mode": "peer",
        "scouting": { "multicast": { "enabled": false }, "gossip": { "autoconnect": { "router": [], "peer": [], "client": [] } } },
        "transport": {
            "link": {
                "rx": { "max_message_size": MAX_MESSAGE_SIZE },
                "tx": { "queue": { "congestion_control": { "block": { "wait_before_close": 600_000_000u64 } } } },
            },
            "auth": { "usrpwd": usrpwd },
        },
    });
    if let Some(acl) = acl {
        c["access_control"] = acl;
    }
    if users.is_none() {
        // Only the learner listens (zenoh's default is every interface, on a random port).
        c["listen"] = serde_json::json!({ "endpoints": [] });
    }
    c
}

/// The learner's access control for run `keys` with actors `actors` (the table above).
pub fn access_control(keys: &RunKeys, actors: &[String]) -> Result<serde_json::Value, KeyError> {
    let reads = ["declare_subscriber", "query"];
    let watch = ["declare_liveliness_subscriber", "liveliness_query"];
    let rule = |id: &str, messages: &[&str], flows: &[&str], key_exprs: Vec<String>| serde_json::json!({ "id": id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs });
    let declarations = [
        "declare_subscriber",
        "declare_queryable",
        "liveliness_token",
        "declare_liveliness_subscriber",
        "liveliness_query",
        "query",
        "reply",
        "delete",
    ];
    let mut rules = vec![
        // What the learner sends everyone: its declarations (so puts are routed to it), the
        // policy and the query; what it puts on one actor's keys goes to that actor only.
        rule("learner-declares", &declarations, &["egress"], vec!["**".into()]),
        rule("learner-puts", &["put"], &["egress"], vec![keys.policy(), keys.teacher_query()]),
        rule("watch-the-learner", &watch, &["ingress"], vec![keys.alive_all("learner")]),
        rule("teacher-reads", &reads, &["ingress"], vec![keys.teacher_query()]),
        rule("teacher-puts", &["put"], &["ingress"], vec![keys.teacher_labels()]),
        rule("teacher-alive", &["liveliness_token"], &["ingress"], vec![keys.alive_all("teacher")]),
    ];
    let mut subjects = vec![
        serde_json::json!({ "id": "everyone" }),
        serde_json::json!({ "id": "teachers", "usernames": ["teacher"] }),
    ];
    let mut policies = vec![
        serde_json::json!({ "rules": ["learner-declares", "learner-puts"], "subjects": ["everyone"] }),
        serde_json::json!({ "rules": ["watch-the-learner", "teacher-reads", "teacher-puts", "teacher-alive"], "subjects": ["teachers"] }),
    ];
    for id in actors {
        let user = actor_user(id);
        let (sends, puts, alive, reads_id) =
            (format!("{user}-sends"), format!("{user}-puts"), format!("{user}-alive"), format!("{user}-reads"));
        rules.push(rule(&sends, &["put"], &["egress"], vec![keys.pace(id)?, keys.eval_request(id)?]));
        rules.push(rule(
            &puts,
            &["put"],
            &["ingress"],
            vec![keys.transitions(id)?, keys.join(id)?, keys.eval_result(id)?],
        ));
        rules.push(rule(&alive, &["liveliness_token"], &["ingress"], vec![keys.alive("actor", id)?]));
        rules.push(rule(
            &reads_id,
            &reads,
            &["ingress"],
            vec![keys.policy(), keys.run_info(), keys.pace(id)?, keys.eval_request(id)?],
        ));
        subjects.push(serde_json::json!({ "id": user, "usernames": [user] }));
        policies.push(
            serde_json::json!({ "rules": [sends, puts, alive, reads_id, "watch-the-learner"], "subjects": [user] }),
        );
    }
    Ok(serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

/// A run's credentials, as [`write_run_credentials`] wrote them.
#[derive(Debug, Clone)]
pub struct RunCredentials {
    pub learner: PathBuf,
    pub teacher: PathBuf,
    /// Each actor id's config (`actor-<id>.json5`), in the order given.
    pub actors: Vec<(String, PathBuf)>,
}

/// Makes `dir` (mode 0700) with a zenoh config for the learner (`learner.json5`), the
/// teacher (`teacher.json5`) and each of `actors` (`actor-<id>.json5`), and the users the
/// learner accepts (`users`), fresh passwords each time. An actor id must be a key segment,
/// and at least one is needed.
pub fn write_run_credentials(dir: &Path, keys: &RunKeys, actors: &[String]) -> Result<RunCredentials, TrustError> {
    let err = |source| TrustError { path: dir.to_path_buf(), source };
    let invalid = |why: String| err(std::io::Error::new(std::io::ErrorKind::InvalidInput, why));
    if actors.is_empty() {
        return Err(invalid("no actor ids: give at least one (--actors a0,a1)".into()));
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(twice) = actors.iter().find(|a| !seen.insert(a.as_str())) {
        return Err(invalid(format!("actor id {twice} given twice")));
    }
    let acl = access_control(keys, actors).map_err(|e| invalid(e.to_string()))?;
    std::fs::create_dir_all(dir).map_err(err)?;
    #[cfg(unix)]
    std::fs::set_permissions(dir, std::os::unix::fs::PermissionsExt::from_mode(0o700)).map_err(err)?;
    let mut users: Vec<(String, String)> = vec![("learner".into(), password()), ("teacher".into(), password())];
    users.extend(actors.iter().map(|a| (actor_user(a), password())));
    let dictionary_path = dir.join("users");
    let dictionary: String = users.iter().map(|(u, p)| format!("{u}:{p}\n")).collect();
    private(&dictionary_path, &dictionary)?;
    let mut paths = Vec::new();
    for (i, (user, pw)) in users.iter().enumerate() {
        let config = if i == 0 {
            role_config(user, pw, Some(&dictionary_path), Some(acl.clone()))
        } else {
            role_config(user, pw, None, None)
        };
        let path = dir.join(format!("{user}.json5"));
        private(&path, &serde_json::to_string_pretty(&config).expect("a config serialises"))?;
        paths.push(path);
    }
    let mut paths = paths.into_iter();
    Ok(RunCredentials {
        learner: paths.next().expect("the learner's"),
        teacher: paths.next().expect("the teacher's"),
        actors: actors.iter().cloned().zip(paths).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_run_gets_private_configs_that_zenoh_reads_with_fresh_passwords() {
        let dir = std::env::temp_dir().join(format!("reed-trust-{}", std::process::id()));
        let keys = RunKeys::new("trust-test").unwrap();
        let actors = ["a0".to_string(), "a1".to_string()];
        let creds = write_run_credentials(&dir, &keys, &actors).unwrap();
        let paths: Vec<PathBuf> = [creds.learner.clone(), creds.teacher.clone()]
            .into_iter()
            .chain(creds.actors.iter().map(|(_, p)| p.clone()))
            .collect();
        assert_eq!(creds.actors[1], ("a1".to_string(), dir.join("actor-a1.json5")));
        let first = std::fs::read_to_string(dir.join("users")).unwrap();
        for p in paths.iter().chain([&dir.join("users")]) {
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                assert_eq!(std::fs::metadata(p).unwrap().permissions().mode() & 0o777, 0o600, "{}", p.display());
            }
        }
        for p in &paths {
            let c = zenoh::Config::from_file(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let auto = c.get_json("scouting/gossip/autoconnect").unwrap();
            assert!(auto.contains("\"peer\":[]"), "{auto}");
            assert_eq!(c.get_json("transport/link/rx/max_message_size").unwrap(), MAX_MESSAGE_SIZE.to_string());
        }
        let learner = zenoh::Config::from_file(&paths[0]).unwrap();
        assert_eq!(learner.get_json("access_control/enabled").unwrap(), "true");
        assert!(learner.get_json("access_control/subjects").unwrap().contains("\"actor-a1\""));
        for bad in [&[][..], &["a0".to_string(), "a0".to_string()][..], &["a/0".to_string()][..]] {
            assert!(write_run_credentials(&dir, &keys, bad).is_err(), "{bad:?}");
        }
        write_run_credentials(&dir, &keys, &actors).unwrap();
        assert_ne!(std::fs::read_to_string(dir.join("users")).unwrap(), first, "new passwords each time");
        std::fs::remove_dir_all(&dir).ok();
    }
}
