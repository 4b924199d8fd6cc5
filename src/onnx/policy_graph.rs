//! The exported policy's mean action as an ONNX model: the forward pass of
//! `rwm_nets::policy::PolicyRunner` (deterministic), node for node.
//!
//! Graph (input `obs`, shape `[batch, obs_dim]`):
//!
//! ```text
//! x0 = Clip(Div(Sub(obs, obs_norm.mean), Sqrt(Add(obs_norm.var, 1e-8))), -10, 10)
//! x_{i+1} = act(Gemm(x_i, actor.layer<i>.weight, actor.layer<i>.bias, transB=1))   hidden layers
//! mu = Gemm(x_k, actor.layer<k>.weight, actor.layer<k>.bias, transB=1)               output `mu`
//! action = Clip(mu, -1, 1)                                                            output `action`
//! ```
//!
//! The weights keep the safetensors' names and their `[out, in]` layout (Gemm's transB),
//! and the normalizer's variance stays raw, so the ONNX file and `policy.safetensors` can
//! be compared tensor by tensor. Opset 17 (IR version 8) runs on every onnxruntime since
//! 1.13 and every operator used here has had its present form since opset 13.
use std::collections::BTreeMap;

use rwm_nets::mlp::Activation;
use rwm_nets::policy::PolicyConfig;

use super::protobuf::Message;

/// ONNX IR version of the file (IR 8 goes with opset 17).
const IR_VERSION: i64 = 8;
/// Version of the default operator set the graph uses.
pub(crate) const OPSET: i64 = 17;
/// TensorProto.DataType FLOAT.
const FLOAT: i64 = 1;
/// AttributeProto.AttributeType FLOAT and INT.
const ATTR_FLOAT: i64 = 1;
const ATTR_INT: i64 = 2;
/// The normalizer's epsilon and clip, as `rwm_nets::policy` applies them.
const NORM_EPS: f32 = 1e-8;
const NORMALIZED_CLIP: f32 = 10.0;

/// A float tensor by value: its shape and its elements in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FloatTensor {
    /// Shape (empty for a scalar).
    pub(crate) dims: Vec<usize>,
    /// Elements, row-major.
    pub(crate) data: Vec<f32>,
}

/// What can stop a policy from becoming an ONNX graph.
#[derive(Debug, thiserror::Error)]
pub(crate) enum OnnxError {
    /// A tensor the forward pass reads is absent or has another shape.
    #[error("the policy's {name} is {got}, the architecture (obs_dim {obs_dim}, hidden {hidden:?}, act_dim {act_dim}) needs shape {want:?}; export the weights and the policy.json of the same network")]
    Tensor {
        /// The tensor's name.
        name: String,
        /// What was found ("missing" or its shape).
        got: String,
        /// The shape needed.
        want: Vec<usize>,
        /// Architecture's observation width.
        obs_dim: usize,
        /// Architecture's hidden sizes.
        hidden: Vec<usize>,
        /// Architecture's action width.
        act_dim: usize,
    },
}

/// Who wrote the file and for which robot: ONNX metadata, read back by any ONNX tool.
#[derive(Debug, Clone, Default)]
pub(crate) struct ModelInfo {
    /// `key = value` pairs stored as `metadata_props` (robot, task, spec digest, ...).
    pub(crate) metadata: Vec<(String, String)>,
}

/// The ONNX model (a serialized ModelProto) of the policy's mean action.
pub(crate) fn policy_onnx(
    config: &PolicyConfig,
    tensors: &BTreeMap<String, FloatTensor>,
    info: &ModelInfo,
) -> Result<Vec<u8>, OnnxError> {
    let (obs_dim, act_dim) = (config.obs_dim, config.act_dim);
    let mut graph = Graph::default();
    let scalar = |v: f32| FloatTensor { dims: vec![], data: vec![v] };
    // Only the normalizer's elements matter (a [1, obs_dim] statistic is the same vector).
    let norm = |name: &str| -> Result<FloatTensor, OnnxError> {
        match tensors.get(name) {
            Some(t) if t.data.len() == obs_dim => Ok(FloatTensor { dims: vec![obs_dim], data: t.data.clone() }),
            found => Err(tensor_error(config, name, found, vec![obs_dim])),
        }
    };
    graph.initializer("obs_norm.mean", &norm("obs_norm.mean")?);
    graph.initializer("obs_norm.var", &norm("obs_norm.var")?);
    graph.initializer("obs_norm.eps", &scalar(NORM_EPS));
    graph.initializer("obs_norm.clip_min", &scalar(-NORMALIZED_CLIP));
    graph.initializer("obs_norm.clip_max", &scalar(NORMALIZED_CLIP));
    graph.initializer("action.clip_min", &scalar(-1.0));
    graph.initializer("action.clip_max", &scalar(1.0));

    // x0 = clip((o - mean) / sqrt(var + 1e-8), -10, 10)
    graph.node("Sub", &["obs", "obs_norm.mean"], "obs_centred", &[]);
    graph.node("Add", &["obs_norm.var", "obs_norm.eps"], "obs_norm.var_eps", &[]);
    graph.node("Sqrt", &["obs_norm.var_eps"], "obs_norm.std", &[]);
    graph.node("Div", &["obs_centred", "obs_norm.std"], "obs_scaled", &[]);
    graph.node("Clip", &["obs_scaled", "obs_norm.clip_min", "obs_norm.clip_max"], "x0", &[]);

    let sizes: Vec<usize> = std::iter::once(obs_dim).chain(config.hidden.iter().copied()).chain([act_dim]).collect();
    let last = sizes.len() - 2;
    let mut x = "x0".to_owned();
    for (i, w) in sizes.windows(2).enumerate() {
        let (weight, bias) = (format!("actor.layer{i}.weight"), format!("actor.layer{i}.bias"));
        graph.initializer(&weight, tensor(config, tensors, &weight, vec![w[1], w[0]])?);
        graph.initializer(&bias, tensor(config, tensors, &bias, vec![w[1]])?);
        // y = x W^T + b: the weights stay [out, in] as libtorch stores them.
        let linear = if i == last { "mu".to_owned() } else { format!("layer{i}.linear") };
        graph.node("Gemm", &[x.as_str(), weight.as_str(), bias.as_str()], &linear, &[Attribute::Int("transB", 1)]);
        if i == last {
            break;
        }
        let out = format!("x{}", i + 1);
        match config.activation {
            Activation::Elu => graph.node("Elu", &[linear.as_str()], &out, &[Attribute::Float("alpha", 1.0)]),
            Activation::Relu => graph.node("Relu", &[linear.as_str()], &out, &[]),
            Activation::Tanh => graph.node("Tanh", &[linear.as_str()], &out, &[]),
        }
        x = out;
    }
    graph.node("Clip", &["mu", "action.clip_min", "action.clip_max"], "action", &[]);

    // GraphProto: node 1, name 2, initializer 5, doc_string 10, input 11, output 12.
    let mut g = Message::new();
    for node in &graph.nodes {
        g.message(1, node);
    }
    g.string(2, "rwm_policy");
    for init in &graph.initializers {
        g.message(5, init);
    }
    g.string(
        10,
        "The mean action mu(o) of an rwm policy: normalize, MLP; `action` is clip(mu, -1, 1), what the robot executes.",
    );
    g.message(11, &value_info("obs", obs_dim));
    g.message(12, &value_info("mu", act_dim));
    g.message(12, &value_info("action", act_dim));

    // ModelProto: ir_version 1, producer_name 2, producer_version 3, doc_string 6,
    // graph 7, opset_import 8, metadata_props 14.
    let mut opset = Message::new();
    opset.string(1, "").int64(2, OPSET);
    let mut model = Message::new();
    model.int64(1, IR_VERSION).string(2, "rwm").string(3, env!("CARGO_PKG_VERSION"));
    model.string(6, "rwm export: the policy's mean action (see policy.json's `forward`).");
    model.message(7, &g).message(8, &opset);
    for (key, value) in &info.metadata {
        let mut entry = Message::new();
        entry.string(1, key).string(2, value);
        model.message(14, &entry);
    }
    Ok(model.into_bytes())
}

/// The tensor `name` of shape `want`, or the error naming what was found instead.
fn tensor<'a>(
    config: &PolicyConfig,
    tensors: &'a BTreeMap<String, FloatTensor>,
    name: &str,
    want: Vec<usize>,
) -> Result<&'a FloatTensor, OnnxError> {
    match tensors.get(name) {
        Some(t) if t.dims == want && t.data.len() == want.iter().product::<usize>() => Ok(t),
        found => Err(tensor_error(config, name, found, want)),
    }
}

/// The error for a tensor the graph needs that is absent (`found` None) or of another shape.
fn tensor_error(config: &PolicyConfig, name: &str, found: Option<&FloatTensor>, want: Vec<usize>) -> OnnxError {
    OnnxError::Tensor {
        name: name.to_owned(),
        got: found.map_or("missing".to_owned(), |t| format!("of shape {:?}", t.dims)),
        want,
        obs_dim: config.obs_dim,
        hidden: config.hidden.clone(),
        act_dim: config.act_dim,
    }
}

/// A node attribute.
enum Attribute {
    Float(&'static str, f32),
    Int(&'static str, i64),
}

/// Nodes and initializers, encoded as they are added.
#[derive(Default)]
struct Graph {
    nodes: Vec<Message>,
    initializers: Vec<Message>,
}

impl Graph {
    /// NodeProto: input 1, output 2, name 3, op_type 4, attribute 5.
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attributes: &[Attribute]) {
        let mut n = Message::new();
        for i in inputs {
            n.string(1, i);
        }
        n.string(2, output).string(3, output).string(4, op);
        for a in attributes {
            // AttributeProto: name 1, f 2, i 3, type 20.
            let mut m = Message::new();
            match *a {
                Attribute::Float(name, f) => m.string(1, name).float(2, f).int64(20, ATTR_FLOAT),
                Attribute::Int(name, i) => m.string(1, name).int64(3, i).int64(20, ATTR_INT),
            };
            n.message(5, &m);
        }
        self.nodes.push(n);
    }

    /// TensorProto: dims 1, data_type 2, name 8, raw_data 9 (little-endian floats).
    fn initializer(&mut self, name: &str, t: &FloatTensor) {
        let dims: Vec<i64> = t.dims.iter().map(|&d| d as i64).collect();
        let raw: Vec<u8> = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut m = Message::new();
        if !dims.is_empty() {
            m.packed_int64(1, &dims);
        }
        m.int64(2, FLOAT).string(8, name).bytes(9, &raw);
        self.initializers.push(m);
    }
}

/// ValueInfoProto of a float matrix `[batch, width]`: name 1, type 2 (TypeProto.tensor_type
/// 1: elem_type 1, shape 2 (dim 1: dim_value 1 or dim_param 2)).
fn value_info(name: &str, width: usize) -> Message {
    let mut batch = Message::new();
    batch.string(2, "batch");
    let mut cols = Message::new();
    cols.int64(1, width as i64);
    let mut shape = Message::new();
    shape.message(1, &batch).message(1, &cols);
    let mut tensor = Message::new();
    tensor.int64(1, FLOAT).message(2, &shape);
    let mut ty = Message::new();
    ty.message(1, &tensor);
    let mut v = Message::new();
    v.string(1, name).message(2, &ty);
    v
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A reader of the fields of one message (number, wire type, payload) for the checks.
    fn fields(mut b: &[u8]) -> Vec<(u64, u64, Vec<u8>)> {
        fn varint(b: &mut &[u8]) -> u64 {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7f) << shift;
                if byte < 0x80 {
                    return v;
                }
                shift += 7;
            }
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let key = varint(&mut b);
            let payload = match key & 7 {
                0 => varint(&mut b).to_le_bytes().to_vec(),
                5 => {
                    let (p, rest) = b.split_at(4);
                    b = rest;
                    p.to_vec()
                }
                2 => {
                    let n = varint(&mut b) as usize;
                    let (p, rest) = b.split_at(n);
                    b = rest;
                    p.to_vec()
                }
                w => panic!("wire type {w}"),
            };
            out.push((key >> 3, key & 7, payload));
        }
        out
    }

    fn tiny(hidden: Vec<usize>) -> (PolicyConfig, BTreeMap<String, FloatTensor>) {
        let config = PolicyConfig { hidden, ..PolicyConfig::new(3, 2) };
        let sizes: Vec<usize> = [3].into_iter().chain(config.hidden.iter().copied()).chain([2]).collect();
        let mut t = BTreeMap::new();
        let mut put = |name: String, dims: Vec<usize>| {
            let n = dims.iter().product::<usize>();
            t.insert(name, FloatTensor { dims, data: (0..n).map(|i| i as f32 * 0.1).collect() });
        };
        for (i, w) in sizes.windows(2).enumerate() {
            put(format!("actor.layer{i}.weight"), vec![w[1], w[0]]);
            put(format!("actor.layer{i}.bias"), vec![w[1]]);
        }
        put("obs_norm.mean".into(), vec![3]);
        put("obs_norm.var".into(), vec![3]);
        (config, t)
    }

    /// The graph holds the normalization, one Gemm per layer with an Elu between, and the
    /// clip of the action, in order; every weight is an initializer under its own name.
    #[test]
    fn the_graph_is_normalize_gemm_elu_gemm_clip_with_the_weights_by_name() {
        let (config, tensors) = tiny(vec![4]);
        let info = ModelInfo { metadata: vec![("robot".into(), "pendulum".into())] };
        let bytes = policy_onnx(&config, &tensors, &info).unwrap();
        let model = fields(&bytes);
        let numbers: Vec<u64> = model.iter().map(|f| f.0).collect();
        assert_eq!(numbers, [1, 2, 3, 6, 7, 8, 14]);
        assert_eq!(model[0].2[0], IR_VERSION as u8);
        let graph = fields(&model.iter().find(|f| f.0 == 7).unwrap().2);
        let ops: Vec<String> = graph
            .iter()
            .filter(|f| f.0 == 1)
            .map(|f| {
                let op = fields(&f.2).into_iter().find(|g| g.0 == 4).unwrap().2;
                String::from_utf8(op).unwrap()
            })
            .collect();
        assert_eq!(ops, ["Sub", "Add", "Sqrt", "Div", "Clip", "Gemm", "Elu", "Gemm", "Clip"]);
        let names: Vec<String> = graph
            .iter()
            .filter(|f| f.0 == 5)
            .map(|f| String::from_utf8(fields(&f.2).into_iter().find(|g| g.0 == 8).unwrap().2).unwrap())
            .collect();
        for want in ["actor.layer0.weight", "actor.layer1.bias", "obs_norm.mean", "obs_norm.var"] {
            assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
        }
        // The first layer's weights, [4, 3], as 12 little-endian floats.
        let w0 = graph
            .iter()
            .filter(|f| f.0 == 5)
            .map(|f| fields(&f.2))
            .find(|t| t.iter().any(|g| g.0 == 8 && g.2 == b"actor.layer0.weight"))
            .unwrap();
        let raw = &w0.iter().find(|g| g.0 == 9).unwrap().2;
        assert_eq!(raw.len(), 12 * 4);
        assert_eq!(f32::from_le_bytes(raw[4..8].try_into().unwrap()), 0.1);
    }

    #[test]
    fn a_missing_or_misshapen_weight_names_the_tensor_and_the_shape_it_needs() {
        let (config, mut tensors) = tiny(vec![4]);
        tensors.remove("actor.layer1.weight");
        let err = policy_onnx(&config, &tensors, &ModelInfo::default()).unwrap_err().to_string();
        assert!(err.contains("actor.layer1.weight is missing") && err.contains("[2, 4]"), "{err}");
        let (config, tensors) = tiny(vec![5]);
        let err = policy_onnx(&PolicyConfig { hidden: vec![4], ..config }, &tensors, &ModelInfo::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("actor.layer0.weight is of shape [5, 3]") && err.contains("[4, 3]"), "{err}");
    }
}
