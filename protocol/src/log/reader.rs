//! Reads recorder files back as a dataset.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::messages::{RobotSpec, TransitionBatch, Wire};

/// What one file held.
#[derive(Debug, Clone, PartialEq)]
pub struct FileReport {
    /// The file.
    pub path: PathBuf,
    /// Transition batches read from it.
    pub(crate) batches: usize,
    /// `Some(reason)` when the file ended early (a killed recorder): everything
    /// before the reason was read.
    pub truncated: Option<String>,
}

/// Specs and transition batches from a set of MCAP files.
#[derive(Debug, Default)]
pub struct Dataset {
    /// Actor id -> its spec.
    pub specs: BTreeMap<String, RobotSpec>,
    /// Every batch, in file order.
    pub batches: Vec<TransitionBatch>,
    /// One report per file.
    pub files: Vec<FileReport>,
    /// Messages that did not decode (counted, skipped).
    pub bad_messages: usize,
    /// Batches found in more than one file, kept once.
    pub repeated: usize,
}

impl Dataset {
    /// Transitions in all batches.
    pub fn transitions(&self) -> usize {
        self.batches.iter().map(|b| b.count as usize).sum()
    }
}

/// The `.mcap` files in `path` (sorted) when it is a folder, else `[path]`.
pub(crate) fn mcap_files(path: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("cannot list {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
        Ok(files)
    } else if path.exists() {
        Ok(vec![path.to_owned()])
    } else {
        anyhow::bail!("{} does not exist: pass an MCAP file or a folder of them (the recorder's --dir)", path.display())
    }
}

/// Reads every file (or folder of files) in `paths`. A batch is identified by (actor,
/// epoch, seq): one that is in two files (written by a recorder that was killed before it
/// could confirm it, then resent to the next) is kept once.
pub fn read_dataset(paths: &[PathBuf]) -> anyhow::Result<Dataset> {
    let mut data = Dataset::default();
    for p in paths {
        for file in mcap_files(p)? {
            read_file(&file, &mut data)?;
        }
    }
    let mut seen = std::collections::HashSet::new();
    let before = data.batches.len();
    data.batches.retain(|b| seen.insert((b.actor_id.clone(), b.epoch, b.seq)));
    data.repeated = before - data.batches.len();
    Ok(data)
}

fn read_file(path: &Path, data: &mut Dataset) -> anyhow::Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .with_context(|| format!("{} is not an MCAP file", path.display()))?;
    let mut report = FileReport { path: path.to_owned(), batches: 0, truncated: None };
    for msg in stream {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                report.truncated = Some(e.to_string());
                break;
            }
        };
        let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str());
        match schema {
            Some(RobotSpec::NAME) => match RobotSpec::from_bytes(&msg.data) {
                Ok(s) => {
                    data.specs.insert(s.actor_id.clone(), s);
                }
                Err(_) => data.bad_messages += 1,
            },
            Some(TransitionBatch::NAME) => match TransitionBatch::from_bytes(&msg.data) {
                Ok(b) => {
                    data.batches.push(b);
                    report.batches += 1;
                }
                Err(_) => data.bad_messages += 1,
            },
            _ => {}
        }
    }
    data.files.push(report);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::{LogWriter, LogWriterConfig};
    use crate::messages::VectorLayout;

    fn spec(id: &str) -> RobotSpec {
        RobotSpec {
            actor_id: id.into(),
            robot: "pendulum".into(),
            task: "pendulum_swingup".into(),
            dt: 0.02,
            observation: Some(VectorLayout::from_fields(&[("q", 2, "rad")])),
            action: Some(VectorLayout::from_fields(&[("a", 1, "1")])),
            ..Default::default()
        }
    }

    fn batch(id: &str, seq: u64, n: u32) -> TransitionBatch {
        let n_ = n as usize;
        TransitionBatch {
            actor_id: id.into(),
            seq,
            count: n,
            env: (0..n).collect(),
            episode: vec![seq; n_],
            step: vec![1; n_],
            obs: vec![seq as f32; 2 * n_],
            action: vec![0.5; n_],
            reward: vec![1.0; n_],
            next_obs: vec![2.0; 2 * n_],
            terminated: vec![false; n_],
            truncated: vec![false; n_],
            ..Default::default()
        }
    }

    #[test]
    fn written_files_read_back_exactly_and_rotate() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = LogWriterConfig::new(dir.path());
        cfg.max_file_bytes = 20_000;
        cfg.chunk_bytes = 4096;
        let mut w = LogWriter::new(cfg).unwrap();
        for id in ["a", "b"] {
            w.write_spec(&format!("rwm/t/actor/{id}/spec"), &spec(id), 1).unwrap();
        }
        for seq in 0..100 {
            for id in ["a", "b"] {
                let mut b = batch(id, seq, 16);
                let bytes = b.to_bytes();
                w.write_batch(&format!("rwm/t/actor/{id}/transitions"), &b, &bytes, 10 + seq).unwrap();
            }
        }
        let files = w.finish().unwrap();
        assert!(files.len() > 1, "expected rotation, got {files:?}");
        let data = read_dataset(&[dir.path().to_owned()]).unwrap();
        assert_eq!(data.files.len(), files.len());
        assert!(data.files.iter().all(|f| f.truncated.is_none()));
        assert_eq!(data.batches.len(), 200);
        assert_eq!(data.transitions(), 200 * 16);
        assert_eq!(data.specs.len(), 2);
        for id in ["a", "b"] {
            let seqs: Vec<u64> = data.batches.iter().filter(|b| b.actor_id == id).map(|b| b.seq).collect();
            assert_eq!(seqs, (0..100).collect::<Vec<_>>());
        }
        // Every file repeats the specs, so each one is a dataset on its own.
        let last = read_dataset(&[files.last().unwrap().clone()]).unwrap();
        assert_eq!(last.specs.len(), 2);
        // Regression: a rotated file's repeated specs were logged at time 0, so its
        // statistics started in 1970. Each file starts at its first batch's time now.
        for (i, f) in files.iter().enumerate() {
            let bytes = std::fs::read(f).unwrap();
            let stats = mcap::Summary::read(&bytes).unwrap().unwrap().stats.unwrap();
            let floor = if i == 0 { 1 } else { 10 };
            assert!(stats.message_start_time >= floor, "{} starts at {}", f.display(), stats.message_start_time);
            let specs = mcap::MessageStream::new(&bytes)
                .unwrap()
                .filter(|m| m.as_ref().unwrap().channel.topic.ends_with("/spec"))
                .count();
            assert_eq!(specs, 2, "{}: each actor's spec once", f.display());
        }
    }

    #[test]
    fn a_file_cut_short_reads_up_to_its_last_flushed_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = LogWriter::new(LogWriterConfig::new(dir.path())).unwrap();
        w.write_spec("rwm/t/actor/a/spec", &spec("a"), 1).unwrap();
        for seq in 0..10 {
            let mut b = batch("a", seq, 8);
            let bytes = b.to_bytes();
            w.write_batch("rwm/t/actor/a/transitions", &b, &bytes, seq).unwrap();
        }
        w.flush().unwrap();
        let path = w.current_file().unwrap().to_owned();
        // Simulate a kill: the writer is leaked, never finished.
        std::mem::forget(w);
        let data = read_dataset(&[path]).unwrap();
        assert_eq!(data.batches.len(), 10);
        assert_eq!(data.specs.len(), 1);
    }

    /// After a failed write the recorder abandons its file: the flushed part stays
    /// readable, the unflushed tail is not written after it, and `resume` opens a new file
    /// that starts with the specs, so the two files read as one dataset.
    #[test]
    fn an_abandoned_file_keeps_its_flushed_part_and_the_next_file_its_specs() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = LogWriter::new(LogWriterConfig::new(dir.path())).unwrap();
        w.write_spec("rwm/t/actor/a/spec", &spec("a"), 1).unwrap();
        let put = |w: &mut LogWriter, seq: u64| {
            let mut b = batch("a", seq, 8);
            let bytes = b.to_bytes();
            w.write_batch("rwm/t/actor/a/transitions", &b, &bytes, 10 + seq).unwrap();
        };
        (0..5).for_each(|seq| put(&mut w, seq));
        w.flush().unwrap();
        (5..8).for_each(|seq| put(&mut w, seq));
        let first = w.current_file().unwrap().to_owned();
        w.abandon_current();
        assert!(w.current_file().is_none());
        let one = read_dataset(std::slice::from_ref(&first)).unwrap();
        let seqs: Vec<u64> = one.batches.iter().map(|b| b.seq).collect();
        assert_eq!(seqs, (0..5).collect::<Vec<_>>(), "the flushed batches, not the unflushed tail");
        w.resume(20).unwrap();
        (5..10).for_each(|seq| put(&mut w, seq));
        let files = w.finish().unwrap();
        assert_eq!(files.len(), 2, "{files:?}");
        let second = read_dataset(&files[1..]).unwrap();
        assert_eq!(second.specs.len(), 1, "the new file starts with the spec");
        let all = read_dataset(&[dir.path().to_owned()]).unwrap();
        assert_eq!(all.batches.iter().map(|b| b.seq).collect::<Vec<_>>(), (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn a_missing_path_is_named() {
        let err = read_dataset(&[PathBuf::from("/nonexistent/x.mcap")]).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/x.mcap"), "{err}");
    }
}
