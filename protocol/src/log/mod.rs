//! MCAP logs: every transition of every actor, with the protobuf schemas embedded.
//!
//! - [`writer`]: the recorder's writer: chunked, zstd-compressed, rotated by size,
//!   each file self-contained (it repeats the robot specs it needs).
//! - [`reader`]: reads a set of files back as a dataset (specs and transition
//!   batches), tolerating a file whose recorder was killed (it stops at the last
//!   complete chunk and says so).
//!
//! Topics are the zenoh keys the messages travelled on, e.g.
//! `rwm/default/actor/a0/transitions`; message encoding is `protobuf`, schema
//! encoding `protobuf` with the `FileDescriptorSet` of `rwm.proto`.
pub(crate) mod reader;
pub(crate) mod sequence;
pub(crate) mod writer;

pub use reader::{read_dataset, Dataset};
pub use sequence::{Sequences, Verdict};
pub use writer::{LogWriter, LogWriterConfig};
