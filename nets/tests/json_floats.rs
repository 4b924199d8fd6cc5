//! The architectures travel as JSON next to the weights (and sit in every checkpoint):
//! their floats must read back bit for bit, the awkward ones included.
#![allow(clippy::unwrap_used, missing_docs)]

use rwm_nets::policy::PolicyConfig;
use rwm_nets::world_model::WorldModelConfig;

/// Values whose shortest decimal form a fast float parser reads one unit in the last place off.
const AWKWARD: [f64; 4] = [2.2855587005615234, 1.2345678901234568e-300, 0.30000000000000004, -7.450580596923828e-9];
/// Subnormals and extremes.
const EXTREMES: [f64; 5] = [5e-324, f64::MIN_POSITIVE, f64::MAX, f64::MIN, -0.0];

#[test]
fn policy_configs_read_back_bit_for_bit() {
    for x in AWKWARD.into_iter().chain(EXTREMES) {
        let cfg = PolicyConfig { init_std: x, actor_output_gain: x, ..PolicyConfig::new(48, 12) };
        let back = PolicyConfig::from_json(&cfg.to_json()).unwrap();
        assert_eq!(back.init_std.to_bits(), x.to_bits(), "init_std {x:e} came back as {:e}", back.init_std);
        assert_eq!(back.actor_output_gain.to_bits(), x.to_bits());
    }
}

#[test]
fn world_model_configs_read_back_bit_for_bit() {
    // from_json validates: the bounds stay ordered and the floor positive.
    let lows = AWKWARD.map(|x| -x.abs() - 1.0);
    let mut checked = 0;
    for (low, x) in lows.into_iter().zip(AWKWARD).chain([(f64::MIN, f64::MAX), (-1.0, 5e-324)]) {
        let cfg = WorldModelConfig {
            min_log_std_init: low,
            max_log_std_init: x.abs(),
            min_normalizer_std: x.abs().max(5e-324),
            mean_bound_std: Some(x.abs()),
            ..WorldModelConfig::new(45, 12, 8, vec![0, 1])
        };
        let back = WorldModelConfig::from_json(&cfg.to_json()).unwrap();
        let bits = |c: &WorldModelConfig| {
            [c.min_log_std_init, c.max_log_std_init, c.min_normalizer_std, c.mean_bound_std.unwrap()].map(f64::to_bits)
        };
        assert_eq!(bits(&back), bits(&cfg), "{:?} came back as {:?}", cfg, back);
        checked += 1;
    }
    assert_eq!(checked, AWKWARD.len() + 2);
}
