//! ONNX export of a policy, written by hand: ONNX is a protocol-buffers message
//! (`onnx.proto`'s ModelProto), and a policy's forward pass needs only a handful of its
//! fields, so a small encoder stands in for an onnx crate and its generated code.
//!
//! - [`protobuf`]: the wire format (varints, floats, length-delimited fields).
//! - [`policy_graph`]: the policy's mean action as a ModelProto (normalize, Gemm +
//!   activation per layer, clip), which `rwm export` writes as `policy.onnx`.
pub(crate) mod policy_graph;
pub(crate) mod protobuf;

pub(crate) use policy_graph::{policy_onnx, FloatTensor, ModelInfo, OPSET};
