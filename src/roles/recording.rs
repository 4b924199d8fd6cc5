//! Transitions written to MCAP as a recorder writes them (one spec, then transition
//! batches under the actor's key), from a process with no cluster: what `rwm
//! train-model-free --record` and `rwm play --record` write, read back like any recording.

/// `--record`: transitions as actor `actor_id` would publish them, written straight to
/// MCAP (no zenoh: the process is its own recorder), one batch per flush.
pub(crate) struct Recording {
    writer: rwm_protocol::log::LogWriter,
    /// The transitions key the batches are logged under.
    topic: String,
    actor_id: String,
    batch: rwm_protocol::TransitionBatch,
    spec_digest: String,
    seq: u64,
    transitions: u64,
}

impl Recording {
    /// A writer into `dir/mcap` for `envs` environments of `robot`, under cluster
    /// `cluster`'s keys (the spec is the robot's, whose own environment count does not matter).
    pub(crate) fn new(
        dir: &std::path::Path,
        robot: &rwm_actors::VecEnv,
        envs: usize,
        cluster: &str,
        actor_id: String,
    ) -> anyhow::Result<Self> {
        let config = rwm_protocol::log::LogWriterConfig::new(dir.join("mcap"));
        let mut writer = rwm_protocol::log::LogWriter::new(config)?;
        let keys = rwm_protocol::Keys::new(cluster)?;
        let mut spec = rwm_actors::spec_of(robot, &actor_id);
        spec.num_envs = envs as u32;
        writer.write_spec(&keys.actor_spec(&actor_id), &spec, rwm_protocol::metrics::unix_ms() * 1_000_000)?;
        let spec_digest = rwm_protocol::spec::spec_digest(&spec);
        let batch = Self::empty_batch(&actor_id, &spec_digest);
        Ok(Self {
            writer,
            topic: keys.actor_transitions(&actor_id),
            actor_id,
            batch,
            spec_digest,
            seq: 0,
            transitions: 0,
        })
    }

    fn empty_batch(actor_id: &str, spec_digest: &str) -> rwm_protocol::TransitionBatch {
        rwm_protocol::TransitionBatch {
            actor_id: actor_id.to_owned(),
            spec_digest: spec_digest.to_owned(),
            ..Default::default()
        }
    }

    pub(crate) fn push(&mut self, steps: &rwm_actors::StepBatch) {
        steps.append_to(&mut self.batch);
    }

    pub(crate) fn flush_iteration(&mut self) -> anyhow::Result<()> {
        use rwm_protocol::Wire;
        if self.batch.count == 0 {
            return Ok(());
        }
        let now_ns = rwm_protocol::metrics::unix_ms() * 1_000_000;
        self.batch.seq = self.seq;
        self.batch.sent_unix_ns = now_ns;
        let bytes = self.batch.to_bytes();
        self.writer.write_batch(&self.topic, &self.batch, &bytes, now_ns)?;
        self.writer.flush()?;
        self.transitions += u64::from(self.batch.count);
        self.seq += 1;
        self.batch = Self::empty_batch(&self.actor_id, &self.spec_digest);
        Ok(())
    }

    pub(crate) fn finish(mut self) -> anyhow::Result<(usize, u64)> {
        self.flush_iteration()?;
        let files = self.writer.finish()?;
        Ok((files.len(), self.transitions))
    }
}
