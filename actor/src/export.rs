//! `reed-actor export`: a run's policy as an ONNX model, for runtimes outside reed
//! (onnxruntime and the like). The model takes observations `obs` `[N, obs_dim]` (float32, any
//! N) and gives the deterministic action `action` `[N, act_dim]`, the one `Policy::act` gives
//! without noise:
//!
//! - SAC: `Gemm` per layer (`trunk.*`, weights as stored, `transB = 1`) with `Relu` between,
//!   `Slice` of the mean half of the last layer's `[μ, log-std]`, `Tanh`;
//! - PPO: `Sub`/`Mul` by the observation normaliser's mean and `1/√(var + ε)` (as reed
//!   computes it, in f32), `Clip` to ±10, `Gemm` per layer (`pi.*`) with `Tanh` between,
//!   `Clip` to [−1, 1].
//!
//! The actor file's header (`__metadata__`) goes into the model's `metadata_props`. The
//! protobuf is written here by hand (opset 13, IR version 8): the handful of ONNX messages a
//! feed-forward graph needs, field numbers from onnx.proto.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use reed_common::policy::{Activation, Policy};

/// Opset 13: `Slice` and `Clip` take their bounds as inputs, `Gemm`'s C broadcasts.
const OPSET: u64 = 13;
const IR_VERSION: u64 = 8;
/// `TensorProto.DataType`.
const FLOAT: u64 = 1;
const INT64: u64 = 7;
/// `AttributeProto.AttributeType.INT`.
const ATTR_INT: u64 = 2;

/// One protobuf message being written: fields appended in order.
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }

    fn tag(&mut self, field: u64, wire: u64) {
        self.varint((field << 3) | wire);
    }

    /// An int64/int32/enum field (wire type 0); negative values as ten-byte two's complement.
    fn int(&mut self, field: u64, v: i64) -> &mut Self {
        self.tag(field, 0);
        self.varint(v as u64);
        self
    }

    /// A length-delimited field (wire type 2): bytes, a string or a message.
    fn bytes(&mut self, field: u64, b: &[u8]) -> &mut Self {
        self.tag(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }

    fn str(&mut self, field: u64, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }

    fn msg(&mut self, field: u64, m: Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

/// `TensorProto { dims = 1, data_type = 2, name = 8, raw_data = 9 }`, data little-endian.
fn tensor(name: &str, dims: &[usize], data_type: u64, raw: Vec<u8>) -> Msg {
    let mut t = Msg::default();
    for &d in dims {
        t.int(1, d as i64);
    }
    t.int(2, data_type as i64).str(8, name).bytes(9, &raw);
    t
}

fn f32_tensor(name: &str, dims: &[usize], values: &[f32]) -> Msg {
    tensor(name, dims, FLOAT, values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

fn i64_tensor(name: &str, values: &[i64]) -> Msg {
    tensor(name, &[values.len()], INT64, values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// `ValueInfoProto { name = 1, type = 2 }`: a float32 `[N, width]`, N symbolic.
fn batch_of(name: &str, width: usize) -> Msg {
    let mut batch = Msg::default();
    batch.str(2, "N"); // Dimension.dim_param
    let mut cols = Msg::default();
    cols.int(1, width as i64); // Dimension.dim_value
    let mut shape = Msg::default(); // TensorShapeProto { dim = 1 }
    shape.msg(1, batch).msg(1, cols);
    let mut tensor_type = Msg::default(); // TypeProto.Tensor { elem_type = 1, shape = 2 }
    tensor_type.int(1, FLOAT as i64).msg(2, shape);
    let mut ty = Msg::default(); // TypeProto { tensor_type = 1 }
    ty.msg(1, tensor_type);
    let mut v = Msg::default();
    v.str(1, name).msg(2, ty);
    v
}

/// The graph being built: nodes in order, and the tensors they read.
#[derive(Default)]
struct Graph {
    nodes: Vec<Msg>,
    initializers: Vec<Msg>,
}

impl Graph {
    /// `NodeProto { input = 1, output = 2, name = 3, op_type = 4, attribute = 5 }`, with INT
    /// attributes `AttributeProto { name = 1, i = 3, type = 20 }`.
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, ints: &[(&str, i64)]) {
        let mut n = Msg::default();
        for i in inputs {
            n.str(1, i);
        }
        n.str(2, output).str(3, output).str(4, op);
        for (name, v) in ints {
            let mut a = Msg::default();
            a.str(1, name).int(3, *v).int(20, ATTR_INT as i64);
            n.msg(5, a);
        }
        self.nodes.push(n);
    }
}

/// The ONNX model of `policy`'s deterministic action, as bytes.
pub fn onnx_model(policy: &Policy) -> Vec<u8> {
    let (od, ad) = (policy.obs_dim(), policy.act_dim());
    let mut g = Graph::default();
    let mut h = "obs".to_string();
    if let Some(norm) = policy.obs_norm() {
        g.initializers.push(f32_tensor("obs_norm.mean", &[od], norm.mean));
        g.initializers.push(f32_tensor("obs_norm.inv_std", &[od], norm.inv_std));
        g.initializers.push(f32_tensor("obs_norm.lo", &[], &[-norm.clip]));
        g.initializers.push(f32_tensor("obs_norm.hi", &[], &[norm.clip]));
        g.node("Sub", &["obs", "obs_norm.mean"], "obs_centred", &[]);
        g.node("Mul", &["obs_centred", "obs_norm.inv_std"], "obs_scaled", &[]);
        g.node("Clip", &["obs_scaled", "obs_norm.lo", "obs_norm.hi"], "obs_normalised", &[]);
        h = "obs_normalised".into();
    }
    let (prefix, act) = match policy.hidden_activation() {
        Activation::Relu => ("trunk", "Relu"),
        Activation::Tanh => ("pi", "Tanh"),
    };
    let n_layers = policy.layers().len();
    for (k, l) in policy.layers().enumerate() {
        let (w, b) = (format!("{prefix}.{}.weight", 2 * k), format!("{prefix}.{}.bias", 2 * k));
        g.initializers.push(f32_tensor(&w, &[l.output, l.input], l.weight));
        g.initializers.push(f32_tensor(&b, &[l.output], l.bias));
        let out = format!("{prefix}.{}.out", 2 * k);
        g.node("Gemm", &[&h, &w, &b], &out, &[("transB", 1)]);
        h = out;
        if k + 1 < n_layers {
            let activated = format!("{prefix}.{}.{}", 2 * k + 1, act.to_lowercase());
            g.node(act, &[&h], &activated, &[]);
            h = activated;
        }
    }
    if policy.is_ppo() {
        g.initializers.push(f32_tensor("action.lo", &[], &[-1.0]));
        g.initializers.push(f32_tensor("action.hi", &[], &[1.0]));
        g.node("Clip", &[&h, "action.lo", "action.hi"], "action", &[]);
    } else {
        // The last layer gives [μ, raw log-std]: the action is tanh(μ).
        g.initializers.push(i64_tensor("mean.starts", &[0]));
        g.initializers.push(i64_tensor("mean.ends", &[ad as i64]));
        g.initializers.push(i64_tensor("mean.axes", &[1]));
        g.node("Slice", &[&h, "mean.starts", "mean.ends", "mean.axes"], "mean", &[]);
        g.node("Tanh", &["mean"], "action", &[]);
    }

    let meta = policy.metadata();
    let arch = meta.get("architecture").map_or(if policy.is_ppo() { "ppo" } else { "sac" }, String::as_str);
    // GraphProto { node = 1, name = 2, initializer = 5, doc_string = 10, input = 11, output = 12 }
    let mut graph = Msg::default();
    for n in g.nodes {
        graph.msg(1, n);
    }
    graph.str(2, &format!("reed {arch}"));
    for t in g.initializers {
        graph.msg(5, t);
    }
    graph.str(10, &format!("observations obs [N, {od}] -> deterministic actions action [N, {ad}]"));
    graph.msg(11, batch_of("obs", od)).msg(12, batch_of("action", ad));

    // ModelProto { ir_version = 1, producer_name = 2, producer_version = 3, doc_string = 6,
    // graph = 7, opset_import = 8, metadata_props = 14 }
    let mut model = Msg::default();
    model.int(1, IR_VERSION as i64).str(2, "reed").str(3, env!("CARGO_PKG_VERSION"));
    let task = meta.get("task").map_or(String::new(), |t| format!(" on {t}"));
    model.str(6, &format!("A reed {arch} policy{task}: its deterministic action."));
    model.msg(7, graph);
    let mut opset = Msg::default(); // OperatorSetIdProto { domain = 1, version = 2 }
    opset.str(1, "").int(2, OPSET as i64);
    model.msg(8, opset);
    for (k, v) in meta {
        let mut e = Msg::default(); // StringStringEntryProto { key = 1, value = 2 }
        e.str(1, k).str(2, v);
        model.msg(14, e);
    }
    model.0
}

/// The actor file of `policy`: a run directory's `actor.safetensors`, or the file itself.
fn weights_path(policy: &Path) -> PathBuf {
    if policy.is_dir() { policy.join(reed_common::runlog::files::ACTOR_WEIGHTS) } else { policy.to_path_buf() }
}

/// `reed-actor export --policy RUN_DIR --onnx OUT`: writes the model, says what it wrote.
pub fn export(policy: &Path, onnx: &Path) -> Result<String> {
    let weights = weights_path(policy);
    ensure!(weights.is_file(), "{} is not an actor file (a run directory holds actor.safetensors)", weights.display());
    let bytes = std::fs::read(&weights).with_context(|| format!("reading {}", weights.display()))?;
    let p = Policy::from_safetensors(&bytes).with_context(|| weights.display().to_string())?;
    if onnx.is_dir() {
        bail!("--onnx {} is a directory: give the model's file name", onnx.display());
    }
    if let Some(dir) = onnx.parent().filter(|d| !d.as_os_str().is_empty()) {
        ensure!(dir.is_dir(), "--onnx {}: the directory {} does not exist", onnx.display(), dir.display());
    }
    let model = onnx_model(&p);
    std::fs::write(onnx, &model).with_context(|| format!("writing {}", onnx.display()))?;
    let meta = p.metadata();
    let arch = meta.get("architecture").map_or("an actor without a header", String::as_str);
    let task = meta.get("task").map_or(String::new(), |t| format!(" on {t}"));
    Ok(format!(
        "wrote {} ({} bytes): {arch}{task}, obs [N, {}] -> action [N, {}], {} layers",
        onnx.display(),
        model.len(),
        p.obs_dim(),
        p.act_dim(),
        p.layers().len()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One decoded field: (field, wire type, varint value, bytes).
    type Field = (u64, u64, u64, Vec<u8>);

    /// A protobuf message's fields.
    fn fields(mut b: &[u8]) -> Vec<Field> {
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
            let (field, wire) = (key >> 3, key & 7);
            match wire {
                0 => out.push((field, wire, varint(&mut b), vec![])),
                2 => {
                    let n = varint(&mut b) as usize;
                    out.push((field, wire, 0, b[..n].to_vec()));
                    b = &b[n..];
                }
                w => panic!("wire type {w} is not written"),
            }
        }
        out
    }

    fn strings(fs: &[Field], field: u64) -> Vec<String> {
        fs.iter().filter(|f| f.0 == field).map(|f| String::from_utf8(f.3.clone()).unwrap()).collect()
    }

    fn policy(ppo: bool) -> Policy {
        let f = |n: usize, s: f32| (0..n).map(|i| ((i as f32 + s) * 0.61).sin()).collect::<Vec<f32>>();
        let mut t: Vec<(&str, Vec<usize>, Vec<f32>)> = if ppo {
            vec![
                ("pi.0.weight", vec![4, 3], f(12, 0.0)),
                ("pi.0.bias", vec![4], f(4, 1.0)),
                ("pi.2.weight", vec![2, 4], f(8, 2.0)),
                ("pi.2.bias", vec![2], f(2, 3.0)),
                ("log_std", vec![2], vec![0.0; 2]),
            ]
        } else {
            vec![
                ("trunk.0.weight", vec![4, 3], f(12, 0.0)),
                ("trunk.0.bias", vec![4], f(4, 1.0)),
                ("trunk.2.weight", vec![4, 4], f(16, 2.0)),
                ("trunk.2.bias", vec![4], f(4, 3.0)),
            ]
        };
        if ppo {
            t.push(("obs_norm.mean", vec![3], vec![0.1, 0.2, 0.3]));
            t.push(("obs_norm.var", vec![3], vec![1.0, 2.0, 4.0]));
        }
        // safetensors by hand: a u64 header length, the JSON header, the raw f32s.
        let (mut header, mut body) = (serde_json::Map::new(), Vec::<u8>::new());
        for (name, shape, values) in t {
            let start = body.len();
            body.extend(values.iter().flat_map(|x| x.to_le_bytes()));
            header.insert(
                name.into(),
                serde_json::json!({ "dtype": "F32", "shape": shape, "data_offsets": [start, body.len()] }),
            );
        }
        let head = serde_json::to_vec(&header).unwrap();
        let mut file = (head.len() as u64).to_le_bytes().to_vec();
        file.extend(head);
        file.extend(body);
        Policy::from_safetensors(&file).unwrap()
    }

    #[test]
    fn varints_are_protobufs() {
        let mut m = Msg::default();
        m.int(1, 300);
        assert_eq!(m.0, [0x08, 0xac, 0x02]);
        let mut m = Msg::default();
        m.int(2, -1);
        assert_eq!(m.0.len(), 11, "a negative int64 takes ten bytes after its key");
    }

    #[test]
    fn the_graphs_have_the_nodes_of_each_architecture() {
        for (ppo, ops) in [
            (false, vec!["Gemm", "Relu", "Gemm", "Slice", "Tanh"]),
            (true, vec!["Sub", "Mul", "Clip", "Gemm", "Tanh", "Gemm", "Clip"]),
        ] {
            let model = fields(&onnx_model(&policy(ppo)));
            assert_eq!(model[0].0, 1);
            assert_eq!(model[0].2, IR_VERSION);
            let graph = &model.iter().find(|f| f.0 == 7).expect("a graph").3;
            let g = fields(graph);
            let nodes: Vec<Vec<Field>> = g.iter().filter(|f| f.0 == 1).map(|f| fields(&f.3)).collect();
            let got: Vec<String> = nodes.iter().map(|n| strings(n, 4)[0].clone()).collect();
            assert_eq!(got, ops, "ppo {ppo}");
            assert_eq!(strings(nodes.last().unwrap(), 2), ["action"], "the last node gives the action");
            assert_eq!(strings(&nodes[0], 1)[0], "obs", "the first node reads the observations");
            // Every node's inputs are the graph's input, an initializer or an earlier output.
            let mut known: Vec<String> = vec!["obs".into()];
            known.extend(g.iter().filter(|f| f.0 == 5).map(|f| strings(&fields(&f.3), 8)[0].clone()));
            for n in &nodes {
                for i in strings(n, 1) {
                    assert!(known.contains(&i), "{i} is read before it is made");
                }
                known.extend(strings(n, 2));
            }
            let opset = fields(&model.iter().find(|f| f.0 == 8).unwrap().3);
            assert_eq!(opset.iter().find(|f| f.0 == 2).unwrap().2, OPSET);
        }
    }
}
