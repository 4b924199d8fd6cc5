//! Errors of the protocol crate.
use thiserror::Error;

/// Why bytes received on a key could not be turned into a message.
#[derive(Debug, Error)]
pub enum DecodeError {
    /// The bytes are not a valid protobuf encoding of the message.
    #[error("{message}: {len} bytes are not a valid protobuf encoding: {source}")]
    Protobuf {
        /// Full protobuf name of the expected message.
        message: &'static str,
        /// Number of bytes received.
        len: usize,
        /// What prost reported.
        source: prost::DecodeError,
    },
    /// The message was encoded by a peer speaking another protocol version.
    #[error(
        "{message}: protocol version {got}, this build speaks {expected}; run the same rwm version on every machine"
    )]
    Version {
        /// Full protobuf name of the message.
        message: &'static str,
        /// Version found in the message (0 when the field is missing).
        got: u32,
        /// Version of this build.
        expected: u32,
    },
    /// The message decoded but its columns do not have the lengths its header announces.
    #[error("{message}: {what}")]
    Shape {
        /// Full protobuf name of the message.
        message: &'static str,
        /// Which column is wrong, with the lengths.
        what: String,
    },
    /// A JSON message (metrics) did not parse.
    #[error("metrics JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// A cluster name or id that cannot be part of a key expression.
#[derive(Debug, Error)]
#[error("{what} {value:?} cannot be part of a zenoh key: use letters, digits, '-' and '_' only (no '/', '*', '$', '?', '#', spaces), 1 to 64 characters")]
pub struct KeyError {
    /// What the string names ("cluster", "actor id", ...).
    pub(crate) what: &'static str,
    /// The offending value.
    pub(crate) value: String,
}
