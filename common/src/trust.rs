//! Who may say what on a run's zenoh network (the trust model, `docs/trust.md`).
//!
//! A run made by `deploy/run_local.sh` gets its own credentials: one zenoh user per role
//! (`learner`, `teacher`, `actor`), each with a random 128-bit password, in zenoh configs
//! that only the run's owner can read. The learner is the hub: it alone listens, it accepts
//! only those users, and its access control lets each role *publish* only its own keys:
//!
//! | role | may put | may declare a liveliness token |
//! |---|---|---|
//! | actor | `transitions/*`, `join`, `eval` | `alive/actor/*` |
//! | teacher | `teacher/labels` | `alive/teacher/*` |
//!
//! Both may subscribe to and query the run's keys; neither may declare a queryable (so no one
//! but the learner can answer a `policy` query). Everything the learner sends is allowed. The
//! other processes listen nowhere and connect to no peer they hear of, so they hear only the learner: a forged
//! policy, pace or evaluation request cannot reach an actor, nor a forged query the teacher.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::keys::RunKeys;
use crate::wire::MAX_PAYLOAD;

/// The roles with their own zenoh user.
pub const ROLES: [&str; 3] = ["learner", "teacher", "actor"];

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
    c
}

/// The learner's access control for run `keys` (the table above).
pub fn access_control(keys: &RunKeys) -> serde_json::Value {
    let all = keys.everything();
    let reads = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"];
    let rule = |id: &str, messages: &[&str], flows: &[&str], key_exprs: Vec<String>| serde_json::json!({ "id": id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs });
    let every_message = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ];
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            rule("learner-sends", &every_message, &["egress"], vec!["**".into()]),
            rule("read-the-run", &reads, &["ingress"], vec![all]),
            rule("actor-puts", &["put"], &["ingress"], vec![keys.all_transitions(), keys.join(), keys.eval()]),
            rule("actor-alive", &["liveliness_token"], &["ingress"], vec![keys.alive_all("actor")]),
            rule("teacher-puts", &["put"], &["ingress"], vec![keys.teacher_labels()]),
            rule("teacher-alive", &["liveliness_token"], &["ingress"], vec![keys.alive_all("teacher")]),
        ],
        "subjects": [
            { "id": "everyone" },
            { "id": "actors", "usernames": ["actor"] },
            { "id": "teachers", "usernames": ["teacher"] },
        ],
        "policies": [
            { "rules": ["learner-sends"], "subjects": ["everyone"] },
            { "rules": ["read-the-run", "actor-puts", "actor-alive"], "subjects": ["actors"] },
            { "rules": ["read-the-run", "teacher-puts", "teacher-alive"], "subjects": ["teachers"] },
        ],
    })
}

/// Makes `dir` (mode 0700) with a zenoh config per role (`learner.json5`, `teacher.json5`,
/// `actor.json5`) and the users the learner accepts (`users`), fresh passwords each time.
/// Returns the paths of the configs, in [`ROLES`] order.
pub fn write_run_credentials(dir: &Path, keys: &RunKeys) -> Result<Vec<PathBuf>, TrustError> {
    let err = |source| TrustError { path: dir.to_path_buf(), source };
    std::fs::create_dir_all(dir).map_err(err)?;
    #[cfg(unix)]
    std::fs::set_permissions(dir, std::os::unix::fs::PermissionsExt::from_mode(0o700)).map_err(err)?;
    let passwords: Vec<String> = ROLES.iter().map(|_| password()).collect();
    let users = dir.join("users");
    let dictionary: String = ROLES.iter().zip(&passwords).map(|(r, p)| format!("{r}:{p}\n")).collect();
    private(&users, &dictionary)?;
    let mut out = Vec::new();
    for (role, pw) in ROLES.iter().zip(&passwords) {
        let config = match *role {
            "learner" => role_config(role, pw, Some(&users), Some(access_control(keys))),
            _ => role_config(role, pw, None, None),
        };
        let path = dir.join(format!("{role}.json5"));
        private(&path, &serde_json::to_string_pretty(&config).expect("a config serialises"))?;
        out.push(path);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_run_gets_private_configs_that_zenoh_reads_with_fresh_passwords() {
        let dir = std::env::temp_dir().join(format!("reed-trust-{}", std::process::id()));
        let keys = RunKeys::new("trust-test").unwrap();
        let paths = write_run_credentials(&dir, &keys).unwrap();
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
        write_run_credentials(&dir, &keys).unwrap();
        assert_ne!(std::fs::read_to_string(dir.join("users")).unwrap(), first, "new passwords each time");
        std::fs::remove_dir_all(&dir).ok();
    }
}
