//! Who may do what on which key: the zenoh access control a TLS router applies
//! to each peer by the common name `<role>/<id>` of its certificate.
//!
//! Everything not allowed here is denied, and a peer whose certificate is not listed may
//! do nothing. Every listed peer may subscribe, query and watch liveliness anywhere under
//! `rwm/<cluster>/` and is sent what it asked for; it may publish metrics and hold a
//! liveliness token only under its own role and id. Beyond that:
//! - an actor publishes transitions and its spec, and answers for its spec, under its own id;
//! - only the learner publishes weights and answers for the cluster spec and for replay
//!   contexts, so actors never take a policy from anyone else;
//! - an imaginer publishes rollouts under its own id;
//! - a recorder answers for progress under its own id;
//! - an observer (`rwm metrics`) only reads.
use serde_json::{json, Value};

use crate::keys::Keys;

/// Every message kind zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// The keys `role`/`id` may publish (put) and answer for (queryable, reply), besides its
/// metrics and liveliness.
fn own_keys(keys: &Keys, role: &str, id: &str) -> (Vec<String>, Vec<String>) {
    match role {
        "actor" => (vec![keys.actor_transitions(id), keys.actor_spec(id)], vec![keys.actor_spec(id)]),
        "learner" => {
            (vec![keys.policy_weights(), keys.world_model_weights()], vec![keys.cluster_spec(), keys.replay_contexts()])
        }
        "imaginer" => (vec![keys.imaginer_rollouts(id)], vec![]),
        "recorder" => (vec![], vec![keys.recorder_progress(id)]),
        _ => (vec![], vec![]),
    }
}

/// The `access_control` section of a router's zenoh configuration for the cluster of
/// `keys` with these members (`(role, id)` of each certificate issued).
pub fn access_control(keys: &Keys, members: &[(String, String)]) -> Value {
    let all = format!("{}/**", keys.prefix());
    let mut rules = vec![
        json!({"id": "read", "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
               "flows": ["ingress"], "permission": "allow", "key_exprs": [all]}),
        json!({"id": "deliver", "messages": ALL_MESSAGES, "flows": ["egress"], "permission": "allow", "key_exprs": [all]}),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for (i, (role, id)) in members.iter().enumerate() {
        let (mut puts, answers) = own_keys(keys, role, id);
        let mut granted = Vec::new();
        // Metrics and liveliness under the process's own role and id (an observer has no
        // role in the keys, so neither).
        if let Some(r) = crate::keys::Role::parse(role) {
            puts.push(keys.metrics(r, id));
            rules.push(json!({"id": format!("alive-{i}"), "messages": ["liveliness_token"], "flows": ["ingress"],
                              "permission": "allow", "key_exprs": [keys.alive(r, id)]}));
            granted.push(format!("alive-{i}"));
        }
        if !puts.is_empty() {
            rules.push(json!({"id": format!("own-{i}"), "messages": ["put"], "flows": ["ingress"],
                              "permission": "allow", "key_exprs": puts}));
            granted.push(format!("own-{i}"));
        }
        if !answers.is_empty() {
            rules.push(json!({"id": format!("answer-{i}"), "messages": ["declare_queryable", "reply"],
                              "flows": ["ingress"], "permission": "allow", "key_exprs": answers}));
            granted.push(format!("answer-{i}"));
        }
        granted.extend(["read".to_owned(), "deliver".to_owned()]);
        subjects.push(json!({"id": format!("m{i}"), "cert_common_names": [format!("{role}/{id}")]}));
        policies.push(json!({"id": format!("p{i}"), "rules": granted, "subjects": [format!("m{i}")]}));
    }
    json!({"enabled": true, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies})
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule<'v>(acl: &'v Value, id: &str) -> &'v Value {
        acl["rules"].as_array().unwrap().iter().find(|r| r["id"] == id).unwrap()
    }

    #[test]
    fn each_member_publishes_only_its_own_keys() {
        let keys = Keys::new("c").unwrap();
        let members =
            [("actor", "a0"), ("learner", "learner"), ("observer", "me")].map(|(r, i)| (r.to_owned(), i.to_owned()));
        let acl = access_control(&keys, &members);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(
            rule(&acl, "own-0")["key_exprs"],
            json!(["rwm/c/actor/a0/transitions", "rwm/c/actor/a0/spec", "rwm/c/metrics/actor/a0"])
        );
        assert_eq!(rule(&acl, "answer-0")["key_exprs"], json!(["rwm/c/actor/a0/spec"]));
        let learner = rule(&acl, "own-1")["key_exprs"].as_array().unwrap().clone();
        assert!(learner.contains(&json!("rwm/c/weights/policy")));
        assert!(!rule(&acl, "own-0")["key_exprs"].as_array().unwrap().contains(&json!("rwm/c/weights/policy")));
        assert_eq!(acl["subjects"][2]["cert_common_names"], json!(["observer/me"]));
        assert_eq!(acl["policies"][2]["rules"], json!(["read", "deliver"]), "an observer only reads");
        let zenoh_config = {
            let mut c = zenoh::Config::default();
            c.insert_json5("access_control", &acl.to_string()).map(|_| c)
        };
        assert!(zenoh_config.is_ok(), "zenoh takes it: {:?}", zenoh_config.err());
    }
}
