//! The recorder's MCAP writer.
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::Context;

use crate::messages::{RobotSpec, TransitionBatch, Wire, FILE_DESCRIPTOR_SET};

/// Where and how the recorder writes.
#[derive(Debug, Clone)]
pub struct LogWriterConfig {
    /// Folder for the files (created if missing).
    pub(crate) dir: PathBuf,
    /// File name prefix (default: `rwm`).
    pub(crate) prefix: String,
    /// Start a new file once the current one holds this many message bytes
    /// (before compression; default: 256 MiB).
    pub max_file_bytes: u64,
    /// Uncompressed chunk size in bytes (default: 1 MiB).
    pub(crate) chunk_bytes: u64,
}

impl LogWriterConfig {
    /// Defaults for folder `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        LogWriterConfig { dir: dir.into(), prefix: "rwm".into(), max_file_bytes: 256 << 20, chunk_bytes: 1 << 20 }
    }
}

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    message_bytes: u64,
    /// Length of the file at its last successful flush: where its last whole record ends.
    synced_len: u64,
}

/// The end of an MCAP file without a summary: a DataEnd record (no CRC), a Footer record
/// pointing at no summary, and the closing magic (MCAP spec, "Records": opcodes 0x0F, 0x02).
const BARE_END: [u8; 9 + 4 + 9 + 20 + 8] = {
    let mut end = [0u8; 50];
    end[0] = 0x0F; // DataEnd, content: data_section_crc u32
    end[1] = 4;
    end[13] = 0x02; // Footer, content: summary_start u64, summary_offset_start u64, summary_crc u32
    end[14] = 20;
    let magic = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];
    let mut i = 0;
    while i < 8 {
        end[42 + i] = magic[i];
        i += 1;
    }
    end
};

/// Cuts an unfinished file back to its last whole record at `synced_len` and closes it with
/// a bare end, so that any MCAP reader reads what was synced and stops without an error;
/// a file with nothing synced is removed. Best effort: on a full disk the cut frees the
/// space the end needs, and a file that cannot be mended is left as it is.
fn cut_back(path: &std::path::Path, synced_len: u64) -> bool {
    if synced_len == 0 {
        return std::fs::remove_file(path).is_ok();
    }
    let mended = std::fs::OpenOptions::new().write(true).open(path).and_then(|file| {
        use std::io::{Seek, SeekFrom, Write};
        file.set_len(synced_len)?;
        let mut file = file;
        file.seek(SeekFrom::Start(synced_len))?;
        file.write_all(&BARE_END)?;
        file.sync_data()
    });
    if let Err(e) = &mended {
        tracing::warn!(path = %path.display(), "could not close the unfinished recording: {e}");
    }
    mended.is_ok()
}

/// Writes specs and transition batches to a rotating set of MCAP files.
pub struct LogWriter {
    config: LogWriterConfig,
    stamp: String,
    file_index: u32,
    current: Option<OpenFile>,
    /// Spec topic -> encoded spec, repeated at the start of every new file.
    specs: BTreeMap<String, Vec<u8>>,
    finished: Vec<PathBuf>,
    bytes_written: u64,
}

impl LogWriter {
    /// A writer; no file is created until the first message.
    pub fn new(config: LogWriterConfig) -> anyhow::Result<Self> {
        std::fs::create_dir_all(&config.dir)
            .with_context(|| format!("cannot create the recording folder {}", config.dir.display()))?;
        let stamp = format!("{}-{}", crate::metrics::unix_ms() / 1000, std::process::id());
        Ok(LogWriter {
            config,
            stamp,
            file_index: 0,
            current: None,
            specs: BTreeMap::new(),
            finished: Vec::new(),
            bytes_written: 0,
        })
    }

    /// Files finished so far (the current one is not among them).
    pub fn finished_files(&self) -> &[PathBuf] {
        &self.finished
    }

    /// Message bytes written so far (before compression).
    pub fn bytes_written(&self) -> u64 {
        self.bytes_written
    }

    /// The file being written, if any.
    #[cfg(test)]
    pub(crate) fn current_file(&self) -> Option<&std::path::Path> {
        self.current.as_ref().map(|f| f.path.as_path())
    }

    /// Records an actor's spec (also repeated in every later file).
    pub fn write_spec(&mut self, topic: &str, spec: &RobotSpec, log_time_ns: u64) -> anyhow::Result<()> {
        let mut spec = spec.clone();
        let bytes = spec.to_bytes();
        if self.specs.get(topic) == Some(&bytes) {
            return Ok(());
        }
        // A file opened here starts with the specs seen before; this one follows, once.
        let file = self.file(log_time_ns)?;
        write_message(file, topic, RobotSpec::NAME, 0, log_time_ns, log_time_ns, &bytes)?;
        self.bytes_written += bytes.len() as u64;
        self.specs.insert(topic.to_owned(), bytes);
        Ok(())
    }

    /// Records one encoded transition batch as received (its bytes are not re-encoded).
    pub fn write_batch(
        &mut self,
        topic: &str,
        batch: &TransitionBatch,
        encoded: &[u8],
        log_time_ns: u64,
    ) -> anyhow::Result<()> {
        self.rotate_if_full()?;
        let file = self.file(log_time_ns)?;
        write_message(file, topic, TransitionBatch::NAME, batch.seq as u32, log_time_ns, batch.sent_unix_ns, encoded)?;
        self.bytes_written += encoded.len() as u64;
        Ok(())
    }

    /// Ends the current chunk, flushes it and fsyncs the file, so that a crash (of the
    /// process or of the machine) after this loses nothing written before it.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        if let Some(f) = self.current.as_mut() {
            f.writer.flush().with_context(|| format!("flushing {}", f.path.display()))?;
            // fsync applies to the file, whichever descriptor asks.
            File::open(&f.path)
                .and_then(|file| file.sync_data())
                .with_context(|| format!("syncing {} to disk", f.path.display()))?;
            f.synced_len = std::fs::metadata(&f.path).map(|m| m.len()).unwrap_or(f.synced_len);
        }
        Ok(())
    }

    /// Gives up the current file after a failed write or flush (a full or lost disk):
    /// nothing more is written to it; it is cut back to what its last flush synced and
    /// closed so that every MCAP reader reads it without an error (removed if nothing was
    /// synced), and the next message opens a new file. What was written after that flush is
    /// not in the file: the caller must take it again (see [`Self::synced_len`]).
    pub fn abandon_current(&mut self) {
        if let Some(f) = self.current.take() {
            // The unwritten tail of the buffer is dropped, not written after a broken chunk.
            let (_file, _unwritten) = f.writer.into_inner().into_parts();
            cut_back(&f.path, f.synced_len);
            if f.synced_len > 0 {
                self.finished.push(f.path);
            }
        }
    }

    /// Bytes of the current file that its last flush made durable (0 without a file).
    pub fn synced_len(&self) -> u64 {
        self.current.as_ref().map_or(0, |f| f.synced_len)
    }

    /// Opens a new file with every spec seen so far and syncs it: whether the folder takes
    /// writes again (after [`Self::abandon_current`]). A file that cannot be synced is
    /// removed, so that retrying on a full disk leaves no empty files behind.
    pub fn resume(&mut self, log_time_ns: u64) -> anyhow::Result<()> {
        anyhow::ensure!(self.current.is_none(), "resume after abandon_current, not over an open file");
        let synced = self.file(log_time_ns).map(|_| ()).and_then(|()| self.flush());
        if synced.is_err() {
            if let Some(f) = self.current.take() {
                let (_file, _unwritten) = f.writer.into_inner().into_parts();
                let _ = std::fs::remove_file(&f.path);
            }
        }
        synced
    }

    /// Finishes the current file (summary, footer) and returns every finished file.
    pub fn finish(mut self) -> anyhow::Result<Vec<PathBuf>> {
        self.close_current()?;
        Ok(self.finished)
    }

    fn rotate_if_full(&mut self) -> anyhow::Result<()> {
        if self.current.as_ref().is_some_and(|f| f.message_bytes >= self.config.max_file_bytes) {
            self.close_current()?;
        }
        Ok(())
    }

    fn close_current(&mut self) -> anyhow::Result<()> {
        if let Some(mut f) = self.current.take() {
            if let Err(e) = f.writer.finish() {
                // A summary cut short by a full disk would break the file: end it where it
                // was last synced instead.
                let (_file, _unwritten) = f.writer.into_inner().into_parts();
                if f.synced_len > 0 && cut_back(&f.path, f.synced_len) {
                    self.finished.push(f.path.clone());
                }
                return Err(e).with_context(|| format!("finishing {}", f.path.display()));
            }
            drop(f.writer);
            self.finished.push(f.path);
        }
        Ok(())
    }

    /// The open file, or a new one that starts with every spec seen so far, logged at
    /// `log_time_ns` (the time of the message that opens it, so that the file's time range
    /// is that of its contents, not 1970).
    fn file(&mut self, log_time_ns: u64) -> anyhow::Result<&mut OpenFile> {
        if self.current.is_none() {
            let path =
                self.config.dir.join(format!("{}-{}-{:04}.mcap", self.config.prefix, self.stamp, self.file_index));
            self.file_index += 1;
            let out = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
            let started = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .chunk_size(Some(self.config.chunk_bytes))
                .profile("rwm")
                .library(concat!("rwm-protocol ", env!("CARGO_PKG_VERSION")))
                .create(BufWriter::with_capacity(1 << 20, out))
                .with_context(|| format!("cannot start MCAP file {}", path.display()))
                .and_then(|writer| {
                    let mut file = OpenFile {
                        path: path.clone(),
                        writer,
                        channels: HashMap::new(),
                        message_bytes: 0,
                        synced_len: 0,
                    };
                    for (topic, bytes) in &self.specs {
                        write_message(&mut file, topic, RobotSpec::NAME, 0, log_time_ns, log_time_ns, bytes)?;
                    }
                    Ok(file)
                });
            match started {
                Ok(file) => self.current = Some(file),
                Err(e) => {
                    // A file that could not even start (a full disk) is not left behind empty.
                    let _ = std::fs::remove_file(&path);
                    return Err(e);
                }
            }
        }
        Ok(self.current.as_mut().expect("opened above"))
    }
}

fn write_message(
    file: &mut OpenFile,
    topic: &str,
    message_name: &str,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: &[u8],
) -> anyhow::Result<()> {
    let channel = match file.channels.get(topic) {
        Some(&c) => c,
        None => {
            // One schema record per message type: MCAP schemas name one message,
            // and the descriptor set they carry describes all of them.
            let schema = file.writer.add_schema(message_name, "protobuf", FILE_DESCRIPTOR_SET)?;
            let c = file.writer.add_channel(schema, topic, "protobuf", &BTreeMap::new())?;
            file.channels.insert(topic.to_owned(), c);
            c
        }
    };
    file.writer
        .write_to_known_channel(
            &mcap::records::MessageHeader { channel_id: channel, sequence, log_time, publish_time },
            data,
        )
        .with_context(|| format!("writing to {}", file.path.display()))?;
    file.message_bytes += data.len() as u64;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use prost::Message;

    fn batch(seq: u64) -> (TransitionBatch, Vec<u8>) {
        let b = TransitionBatch { actor_id: "a0".into(), seq, count: 1, ..Default::default() };
        let bytes = b.encode_to_vec();
        (b, bytes)
    }

    fn messages(path: &std::path::Path) -> Vec<u32> {
        let bytes = std::fs::read(path).unwrap();
        mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == "t")
            .map(|m| m.sequence)
            .collect()
    }

    #[test]
    fn an_abandoned_file_ends_at_its_last_flush_and_reads_without_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = LogWriter::new(LogWriterConfig::new(dir.path())).unwrap();
        for seq in 0..3 {
            let (b, bytes) = batch(seq);
            w.write_batch("t", &b, &bytes, 1).unwrap();
        }
        w.flush().unwrap();
        let synced = w.synced_len();
        assert!(synced > 0);
        // Written after the flush, then the disk fails: these are not kept.
        for seq in 3..5 {
            let (b, bytes) = batch(seq);
            w.write_batch("t", &b, &bytes, 1).unwrap();
        }
        let path = w.current_file().unwrap().to_owned();
        w.abandon_current();
        assert_eq!(messages(&path), vec![0, 1, 2], "what the flush synced, every record whole");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), synced + BARE_END.len() as u64);
        // A file abandoned before any flush leaves nothing behind.
        let (b, bytes) = batch(5);
        w.write_batch("t", &b, &bytes, 1).unwrap();
        let empty = w.current_file().unwrap().to_owned();
        w.abandon_current();
        assert!(!empty.exists(), "{} was removed", empty.display());
        assert_eq!(w.finish().unwrap(), vec![path]);
    }
}
