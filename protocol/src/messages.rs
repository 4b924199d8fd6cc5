//! The protobuf messages of `proto/rwm.proto` and their versioned encoding.
//!
//! Every message carries [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION) as field 1.
//! [`Wire::from_bytes`] decodes, checks the version and checks column lengths, so a
//! receiver gets either a message it can index without bounds surprises or a
//! [`DecodeError`] to count and log.
use crate::error::DecodeError;
use crate::PROTOCOL_VERSION;

#[allow(missing_docs, clippy::all)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/rwm.v1.rs"));
}
pub use generated::*;

/// The compiled `FileDescriptorSet` of `rwm.proto`: the schema MCAP files embed, so
/// that a client in another language (Python, Foxglove) can decode every message.
pub(crate) const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/rwm_descriptor.bin"));

/// A message that travels over zenoh or into MCAP.
pub trait Wire: prost::Message + Default + Sized {
    /// Full protobuf name, e.g. `rwm.v1.TransitionBatch` (the MCAP schema name).
    const NAME: &'static str;
    /// The version the message was encoded with.
    fn protocol_version(&self) -> u32;
    /// Stamps this build's protocol version.
    fn stamp(&mut self);
    /// Checks that repeated fields have the lengths the header announces.
    fn check_shape(&self) -> Result<(), String> {
        Ok(())
    }

    /// Encodes with this build's protocol version.
    fn to_bytes(&mut self) -> Vec<u8> {
        self.stamp();
        self.encode_to_vec()
    }

    /// Decodes, then checks version and shape.
    fn from_bytes(bytes: &[u8]) -> Result<Self, DecodeError> {
        let msg = Self::decode(bytes).map_err(|source| DecodeError::Protobuf {
            message: Self::NAME,
            len: bytes.len(),
            source,
        })?;
        if msg.protocol_version() != PROTOCOL_VERSION {
            return Err(DecodeError::Version {
                message: Self::NAME,
                got: msg.protocol_version(),
                expected: PROTOCOL_VERSION,
            });
        }
        msg.check_shape().map_err(|what| DecodeError::Shape { message: Self::NAME, what })?;
        Ok(msg)
    }
}

macro_rules! wire {
    ($ty:ident) => {
        impl Wire for $ty {
            const NAME: &'static str = concat!("rwm.v1.", stringify!($ty));
            fn protocol_version(&self) -> u32 {
                self.protocol_version
            }
            fn stamp(&mut self) {
                self.protocol_version = PROTOCOL_VERSION;
            }
            fn check_shape(&self) -> Result<(), String> {
                shape::$ty(self)
            }
        }
    };
}
wire!(RobotSpec);
wire!(TransitionBatch);
wire!(Weights);
wire!(ContextRequest);
wire!(Contexts);
wire!(Rollout);

/// Column-length checks, one function per message (named after it).
#[allow(non_snake_case)]
mod shape {

    /// `len` must be a multiple of `rows` (a column of `rows` rows of any width).
    fn per_row(name: &str, len: usize, rows: usize) -> Result<usize, String> {
        if rows == 0 {
            return if len == 0 { Ok(0) } else { Err(format!("{name} has {len} values for 0 rows")) };
        }
        if !len.is_multiple_of(rows) {
            return Err(format!("{name} has {len} values, not a multiple of {rows} rows"));
        }
        Ok(len / rows)
    }
    fn exact(name: &str, len: usize, want: usize) -> Result<(), String> {
        if len == want {
            Ok(())
        } else {
            Err(format!("{name} has {len} values, expected {want}"))
        }
    }

    pub fn RobotSpec(s: &super::RobotSpec) -> Result<(), String> {
        for (name, layout) in [
            ("observation", &s.observation),
            ("action", &s.action),
            ("privileged", &s.privileged),
            ("policy_observation", &s.policy_observation),
            ("command", &s.command),
        ] {
            if let Some(l) = layout {
                let mut end = 0;
                for f in &l.fields {
                    if f.offset != end {
                        return Err(format!(
                            "{name} layout: field {:?} starts at {}, expected {end}",
                            f.name, f.offset
                        ));
                    }
                    end += f.size;
                }
                if end != l.dim {
                    return Err(format!("{name} layout: fields cover {end} values but dim is {}", l.dim));
                }
            }
        }
        let priv_dim = s.privileged.as_ref().map_or(0, |l| l.dim);
        if let Some(&bad) = s.contact_indices.iter().find(|&&i| i >= priv_dim) {
            return Err(format!("contact index {bad} is outside the privileged vector of {priv_dim}"));
        }
        if !(s.dt > 0.0 && s.dt.is_finite()) {
            return Err(format!("dt {} is not a positive number of seconds", s.dt));
        }
        Ok(())
    }

    pub fn TransitionBatch(b: &super::TransitionBatch) -> Result<(), String> {
        let n = b.count as usize;
        exact("env", b.env.len(), n)?;
        exact("episode", b.episode.len(), n)?;
        exact("step", b.step.len(), n)?;
        exact("reward", b.reward.len(), n)?;
        exact("terminated", b.terminated.len(), n)?;
        exact("truncated", b.truncated.len(), n)?;
        let obs = per_row("obs", b.obs.len(), n)?;
        exact("next_obs", b.next_obs.len(), obs * n)?;
        per_row("action", b.action.len(), n)?;
        per_row("next_privileged", b.next_privileged.len(), n)?;
        per_row("command", b.command.len(), n)?;
        Ok(())
    }

    pub(crate) fn Weights(w: &super::Weights) -> Result<(), String> {
        if w.kind != "policy" && w.kind != "world_model" {
            return Err(format!("kind {:?} is neither \"policy\" nor \"world_model\"", w.kind));
        }
        Ok(())
    }

    pub(crate) fn ContextRequest(_: &super::ContextRequest) -> Result<(), String> {
        Ok(())
    }

    pub(crate) fn Contexts(c: &super::Contexts) -> Result<(), String> {
        let rows = c.count as usize * c.history as usize;
        let obs = per_row("obs", c.obs.len(), rows)?;
        let _ = obs;
        per_row("action", c.action.len(), rows)?;
        per_row("command", c.command.len(), c.count as usize)?;
        Ok(())
    }

    pub(crate) fn Rollout(r: &super::Rollout) -> Result<(), String> {
        let envs = r.envs as usize;
        let n = r.steps as usize * envs;
        exact("log_prob", r.log_prob.len(), n)?;
        exact("value", r.value.len(), n)?;
        exact("reward", r.reward.len(), n)?;
        exact("terminated", r.terminated.len(), n)?;
        exact("truncated", r.truncated.len(), n)?;
        exact("timeout_value", r.timeout_value.len(), n)?;
        let pobs = per_row("policy_obs", r.policy_obs.len(), n)?;
        per_row("action", r.action.len(), n)?;
        exact("last_policy_obs", r.last_policy_obs.len(), pobs * envs)?;
        Ok(())
    }
}

impl VectorLayout {
    /// A layout from `(name, size, unit)` triples, offsets assigned in order.
    pub fn from_fields(fields: &[(&str, u32, &str)]) -> Self {
        let mut offset = 0;
        let fields = fields
            .iter()
            .map(|&(name, size, unit)| {
                let f = VectorField { name: name.to_owned(), offset, size, unit: unit.to_owned() };
                offset += size;
                f
            })
            .collect();
        VectorLayout { fields, dim: offset }
    }
}

impl RobotSpec {
    /// Length of the observation vector o_t.
    pub fn obs_dim(&self) -> usize {
        self.observation.as_ref().map_or(0, |l| l.dim as usize)
    }
    /// Length of the action vector a_t.
    pub fn act_dim(&self) -> usize {
        self.action.as_ref().map_or(0, |l| l.dim as usize)
    }
    /// Length of the privileged vector c_t.
    pub fn priv_dim(&self) -> usize {
        self.privileged.as_ref().map_or(0, |l| l.dim as usize)
    }
    /// Length of the policy observation.
    pub fn policy_obs_dim(&self) -> usize {
        self.policy_observation.as_ref().map_or(0, |l| l.dim as usize)
    }
    /// Length of the command vector.
    pub fn cmd_dim(&self) -> usize {
        self.command.as_ref().map_or(0, |l| l.dim as usize)
    }
}

impl TransitionBatch {
    /// Whether every value (observations, actions, rewards, privileged values, commands) is
    /// finite: what a learner or pretraining admits.
    pub fn all_finite(&self) -> bool {
        [&self.obs, &self.action, &self.next_obs, &self.reward, &self.next_privileged, &self.command]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    }

    /// Checks the row widths against the actor's spec (the header check in
    /// [`Wire::from_bytes`] cannot know them).
    pub fn check_against(&self, spec: &RobotSpec) -> Result<(), DecodeError> {
        let n = self.count as usize;
        let check = |name: &str, len: usize, width: usize| {
            if len == n * width {
                Ok(())
            } else {
                Err(DecodeError::Shape {
                    message: <TransitionBatch as Wire>::NAME,
                    what: format!("{name} has {len} values, expected {n} x {width} for robot {:?}", spec.robot),
                })
            }
        };
        check("obs", self.obs.len(), spec.obs_dim())?;
        check("action", self.action.len(), spec.act_dim())?;
        check("next_privileged", self.next_privileged.len(), spec.priv_dim())?;
        check("command", self.command.len(), spec.cmd_dim())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn sample_spec() -> RobotSpec {
        RobotSpec {
            actor_id: "a0".into(),
            robot: "pendulum".into(),
            task: "pendulum_swingup".into(),
            urdf_digest: "ab".repeat(32),
            dt: 0.02,
            substeps: 4,
            observation: Some(VectorLayout::from_fields(&[("cos_q", 1, "1"), ("sin_q", 1, "1"), ("qdot", 1, "rad/s")])),
            action: Some(VectorLayout::from_fields(&[("q_target", 1, "1")])),
            privileged: Some(VectorLayout::from_fields(&[("tip_height", 1, "m"), ("contact", 1, "1")])),
            policy_observation: Some(VectorLayout::from_fields(&[("state", 3, "1"), ("last_action", 1, "1")])),
            num_envs: 2,
            episode_steps: 500,
            contact_indices: vec![1],
            command: Some(VectorLayout::default()),
            ..Default::default()
        }
    }

    fn sample_batch() -> TransitionBatch {
        TransitionBatch {
            actor_id: "a0".into(),
            seq: 7,
            spec_digest: "d".into(),
            policy_version: 3,
            count: 2,
            sent_unix_ns: 123,
            env: vec![0, 1],
            episode: vec![4, 9],
            step: vec![0, 499],
            obs: vec![1.0, 0.0, 0.5, -1.0, 0.0, 0.25],
            action: vec![0.1, -0.2],
            reward: vec![0.01, 0.02],
            next_obs: vec![0.9, 0.1, 0.4, -0.9, 0.1, 0.2],
            next_privileged: vec![0.3, 0.0, 0.7, 1.0],
            terminated: vec![false, false],
            truncated: vec![false, true],
            command: vec![],
            ..Default::default()
        }
    }

    fn round_trip<M: Wire + PartialEq + std::fmt::Debug + Clone>(mut m: M) {
        let bytes = m.to_bytes();
        let back = M::from_bytes(&bytes).unwrap();
        assert_eq!(back, m);
        assert_eq!(back.protocol_version(), PROTOCOL_VERSION);
    }

    #[test]
    fn every_message_round_trips() {
        round_trip(sample_spec());
        round_trip(sample_batch());
        round_trip(Weights {
            kind: "policy".into(),
            version: 5,
            spec_digest: "x".into(),
            architecture_json: "{}".into(),
            safetensors: vec![1, 2, 3],
            ..Default::default()
        });
        round_trip(ContextRequest { imaginer_id: "i0".into(), count: 4, history: 32, ..Default::default() });
        round_trip(Contexts {
            count: 1,
            history: 2,
            obs: vec![1.0; 6],
            action: vec![0.5; 2],
            command: vec![],
            model_version: 2,
            ..Default::default()
        });
        round_trip(Rollout {
            imaginer_id: "i0".into(),
            policy_version: 1,
            model_version: 1,
            envs: 2,
            steps: 1,
            policy_obs: vec![0.0; 8],
            action: vec![0.0; 2],
            log_prob: vec![0.0; 2],
            value: vec![0.0; 2],
            reward: vec![0.0; 2],
            terminated: vec![false; 2],
            truncated: vec![true; 2],
            last_policy_obs: vec![0.0; 8],
            timeout_value: vec![0.0; 2],
            ..Default::default()
        });
    }

    #[test]
    fn another_version_is_refused_with_both_numbers() {
        let mut b = sample_batch();
        b.stamp();
        b.protocol_version = 99;
        let err = TransitionBatch::from_bytes(&prost::Message::encode_to_vec(&b)).unwrap_err();
        assert!(matches!(err, DecodeError::Version { got: 99, expected: PROTOCOL_VERSION, .. }), "{err}");
    }

    #[test]
    fn ragged_columns_are_refused() {
        let mut b = sample_batch();
        b.reward.pop();
        let err = TransitionBatch::from_bytes(&b.to_bytes()).unwrap_err();
        assert!(err.to_string().contains("reward has 1 values, expected 2"), "{err}");
        let mut b = sample_batch();
        b.next_obs.pop();
        assert!(TransitionBatch::from_bytes(&b.to_bytes()).is_err());
        let mut b = sample_batch();
        b.obs.truncate(5);
        b.next_obs.truncate(5);
        assert!(TransitionBatch::from_bytes(&b.to_bytes()).is_err());
    }

    #[test]
    fn batch_widths_are_checked_against_the_spec() {
        let spec = sample_spec();
        let mut b = sample_batch();
        b.check_against(&spec).unwrap();
        b.action.push(0.0);
        b.action.push(0.0);
        let err = b.check_against(&spec).unwrap_err();
        assert!(err.to_string().contains("action has 4 values, expected 2 x 1"), "{err}");
    }

    #[test]
    fn spec_layout_gaps_are_refused() {
        let mut s = sample_spec();
        s.observation.as_mut().unwrap().fields[1].offset = 5;
        let err = RobotSpec::from_bytes(&s.to_bytes()).unwrap_err();
        assert!(err.to_string().contains("sin_q"), "{err}");
    }

    #[test]
    fn descriptor_set_describes_every_message() {
        let pool = prost_reflect::DescriptorPool::decode(FILE_DESCRIPTOR_SET).unwrap();
        for name in
            [RobotSpec::NAME, TransitionBatch::NAME, Weights::NAME, ContextRequest::NAME, Contexts::NAME, Rollout::NAME]
        {
            let desc = pool.get_message_by_name(name).unwrap_or_else(|| panic!("{name} missing"));
            assert_eq!(desc.get_field(1).unwrap().name(), "protocol_version");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn random_bytes_never_panic_any_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let _ = RobotSpec::from_bytes(&bytes);
            let _ = TransitionBatch::from_bytes(&bytes);
            let _ = Weights::from_bytes(&bytes);
            let _ = ContextRequest::from_bytes(&bytes);
            let _ = Contexts::from_bytes(&bytes);
            let _ = Rollout::from_bytes(&bytes);
            let _ = crate::metrics::MetricsMessage::from_bytes(&bytes);
        }

        #[test]
        fn mutated_batches_never_panic(flip in 0usize..200, value in any::<u8>()) {
            let mut bytes = sample_batch().to_bytes();
            let i = flip % bytes.len();
            bytes[i] = value;
            if let Ok(b) = TransitionBatch::from_bytes(&bytes) {
                let _ = b.check_against(&sample_spec());
            }
        }
    }
}
