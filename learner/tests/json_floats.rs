//! A learner checkpoint keeps its settings as JSON (`manifest.json`, `trainer.json`,
//! `ppo.json`, `policy.json`): a resumed run must carry on with the very same floats.
#![allow(clippy::unwrap_used, missing_docs)]

use rwm_learner::runner::{Mbpo, MbpoConfig};
use rwm_protocol::{RobotSpec, VectorLayout};

/// Values a fast float parser reads one unit in the last place off.
const AWKWARD: [f64; 5] =
    [0.0009856906946328695, 0.9856906946328695, 0.21291890726713458, 0.0073723766175152715, 0.00021291890726713459];

fn spec() -> RobotSpec {
    let layout = |dim| Some(VectorLayout { fields: vec![], dim });
    RobotSpec {
        observation: layout(2),
        action: layout(1),
        privileged: layout(0),
        policy_observation: layout(2),
        command: layout(0),
        ..Default::default()
    }
}

#[test]
fn a_checkpoint_resumes_with_the_same_floats() {
    let mut cfg = MbpoConfig::default();
    let [lr, gamma, clip, entropy, decay] = AWKWARD;
    cfg.world_model.lr = lr;
    cfg.world_model.weight_decay = decay;
    cfg.ppo.learning_rate = lr;
    cfg.ppo.gamma = gamma;
    cfg.ppo.clip = clip;
    cfg.ppo.entropy_coef = entropy;
    cfg.policy_init_std = 2.2855587005615234;
    cfg.policy_output_gain = 1.2345678901234568e-300;
    let dir = tempfile::tempdir().unwrap();
    let first = Mbpo::new(cfg, &spec(), tch::Device::Cpu).unwrap().save_checkpoint(&dir.path().join("a")).unwrap();
    let resumed = Mbpo::load_checkpoint(&first, &spec(), tch::Device::Cpu).unwrap();
    let second = resumed.save_checkpoint(&dir.path().join("b")).unwrap();
    for file in ["manifest.json", "world_model/trainer.json", "policy/ppo.json", "policy/policy.json"] {
        let (a, b) = (first.join(file), second.join(file));
        let (a, b) = (std::fs::read_to_string(a).unwrap(), std::fs::read_to_string(b).unwrap());
        assert_eq!(a, b, "{file} changed on its way through a checkpoint");
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(second.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["config"]["ppo"]["gamma"].as_f64().unwrap().to_bits(), gamma.to_bits());
    assert_eq!(manifest["config"]["policy_init_std"].as_f64().unwrap().to_bits(), 2.2855587005615234f64.to_bits());
}
