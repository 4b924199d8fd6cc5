//! TensorBoard event files: scalars in the `events.out.tfevents.*` format that
//! `tensorboard --logdir` reads, without TensorFlow or a protobuf library. A file is a
//! sequence of TFRecords ([`tfrecord`]), each an `Event` ([`event`]), the first one naming
//! the format's version.
mod crc32c;
mod event;
mod tfrecord;

use std::io::Write;

/// The file name TensorBoard looks for: `events.out.tfevents.<unix seconds>.<host>`.
pub(crate) fn file_name(unix_s: u64, host: &str) -> String {
    format!("events.out.tfevents.{unix_s}.{host}")
}

/// Scalars appended to one event file.
pub(crate) struct EventWriter<W: Write> {
    out: W,
}

impl<W: Write> EventWriter<W> {
    /// Writes the file-version event that opens every event file.
    pub(crate) fn new(mut out: W, wall_time: f64) -> std::io::Result<Self> {
        out.write_all(&tfrecord::frame(&event::file_version(wall_time)))?;
        Ok(EventWriter { out })
    }

    /// One value of the series `tag` at `step`; `wall_time` in seconds since the Unix epoch.
    pub(crate) fn scalar(&mut self, wall_time: f64, step: i64, tag: &str, value: f32) -> std::io::Result<()> {
        self.out.write_all(&tfrecord::frame(&event::scalar(wall_time, step, tag, value)))
    }

    /// Hands what is buffered to the file.
    pub(crate) fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer (for tests).
    #[cfg(test)]
    fn into_inner(self) -> W {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_opens_with_its_version_and_holds_one_record_per_scalar() {
        let mut w = EventWriter::new(Vec::new(), 10.0).unwrap();
        w.scalar(11.0, 3, "learner/learner/losses/value", 0.25).unwrap();
        w.scalar(12.0, 4, "learner/learner/losses/value", f32::NAN).unwrap();
        let records = tfrecord::tests::unframe(&w.into_inner());
        assert_eq!(
            records,
            [
                event::file_version(10.0),
                event::scalar(11.0, 3, "learner/learner/losses/value", 0.25),
                event::scalar(12.0, 4, "learner/learner/losses/value", f32::NAN),
            ]
        );
        assert!(records[0].ends_with(event::FILE_VERSION.as_bytes()));
    }

    #[test]
    fn the_file_name_is_the_one_tensorboard_globs_for() {
        assert_eq!(file_name(1_700_000_000, "lab-1"), "events.out.tfevents.1700000000.lab-1");
    }
}
