//! A [`Policy`] as an ONNX model (opset 17), the format robot-side runtimes load (Isaac Lab
//! exports `policy.onnx` the same way): input `obs` `[batch, num_obs]`, output `actions`
//! `[batch, num_actions]`, the normalisation as `Sub`/`Mul`, each layer a `Gemm` followed by
//! `Elu`/`Relu`/`Tanh`. What a deployment needs besides the weights (robot, wheel mode,
//! the task configuration with its scales and action scales) goes in the model's metadata.
//!
//! The protobuf is written by hand: the handful of messages an MLP needs do not justify a
//! code generator.

use crate::mlp::Activation;
use crate::policy::Policy;

/// Protobuf wire types.
const VARINT: u64 = 0;
const LEN: u64 = 2;
const FIXED32: u64 = 5;

/// One protobuf message being written.
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut x: u64) {
        loop {
            let b = (x & 0x7f) as u8;
            x >>= 7;
            if x == 0 {
                self.0.push(b);
                return;
            }
            self.0.push(b | 0x80);
        }
    }
    fn key(&mut self, field: u64, wire: u64) {
        self.varint(field << 3 | wire);
    }
    fn int(&mut self, field: u64, x: i64) -> &mut Self {
        self.key(field, VARINT);
        self.varint(x as u64);
        self
    }
    fn bytes(&mut self, field: u64, b: &[u8]) -> &mut Self {
        self.key(field, LEN);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u64, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u64, m: &Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
    fn float(&mut self, field: u64, x: f32) -> &mut Self {
        self.key(field, FIXED32);
        self.0.extend_from_slice(&x.to_le_bytes());
        self
    }
}

/// `TensorProto` of f32 `data` with `dims`.
fn tensor(name: &str, dims: &[usize], data: &[f32]) -> Msg {
    let mut t = Msg::default();
    for d in dims {
        t.int(1, *d as i64);
    }
    t.int(2, 1); // FLOAT
    t.str(8, name);
    let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

/// `ValueInfoProto` of a float tensor `[batch, width]`.
fn value_info(name: &str, width: usize) -> Msg {
    let mut batch = Msg::default();
    batch.str(2, "batch");
    let mut w = Msg::default();
    w.int(1, width as i64);
    let mut shape = Msg::default();
    shape.msg(1, &batch).msg(1, &w);
    let mut tt = Msg::default();
    tt.int(1, 1).msg(2, &shape);
    let mut ty = Msg::default();
    ty.msg(1, &tt);
    let mut v = Msg::default();
    v.str(1, name).msg(2, &ty);
    v
}

/// `NodeProto`.
fn node(op: &str, inputs: &[&str], output: &str, attrs: &[Msg]) -> Msg {
    let mut n = Msg::default();
    for i in inputs {
        n.str(1, i);
    }
    n.str(2, output).str(3, output).str(4, op);
    for a in attrs {
        n.msg(5, a);
    }
    n
}

/// The ONNX model of `policy`, with `metadata` key/value pairs.
pub fn to_onnx(policy: &Policy, metadata: &[(String, String)]) -> Vec<u8> {
    let net = &policy.actor;
    let mut graph = Msg::default();
    let mut x = "obs".to_string();
    if !policy.obs_mean.is_empty() {
        let d = policy.obs_mean.len();
        graph.msg(5, &tensor("obs_mean", &[d], &policy.obs_mean));
        graph.msg(5, &tensor("obs_inv_std", &[d], &policy.obs_inv_std));
        graph.msg(1, &node("Sub", &["obs", "obs_mean"], "obs_centered", &[]));
        graph.msg(
            1,
            &node(
                "Mul",
                &["obs_centered", "obs_inv_std"],
                "obs_normalized",
                &[],
            ),
        );
        x = "obs_normalized".into();
    }
    let last = net.layers() - 1;
    for l in 0..net.layers() {
        let (i, o) = (net.sizes[l], net.sizes[l + 1]);
        let off = net.offset(l);
        let (w, b) = (format!("layer{l}.weight"), format!("layer{l}.bias"));
        graph.msg(5, &tensor(&w, &[i, o], &net.params[off..off + i * o]));
        graph.msg(
            5,
            &tensor(&b, &[o], &net.params[off + i * o..off + i * o + o]),
        );
        let z = if l == last {
            "actions".to_string()
        } else {
            format!("layer{l}.z")
        };
        graph.msg(1, &node("Gemm", &[&x, &w, &b], &z, &[]));
        if l != last {
            let h = format!("layer{l}.out");
            let n = match net.activation {
                Activation::Elu => {
                    let mut alpha = Msg::default();
                    alpha.str(1, "alpha").float(2, 1.0).int(20, 1);
                    node("Elu", &[&z], &h, &[alpha])
                }
                Activation::Relu => node("Relu", &[&z], &h, &[]),
                Activation::Tanh => node("Tanh", &[&z], &h, &[]),
            };
            graph.msg(1, &n);
            x = h;
        }
    }
    graph.str(2, "uprise_policy");
    graph.msg(11, &value_info("obs", net.sizes[0]));
    graph.msg(12, &value_info("actions", net.sizes[net.layers()]));

    let mut opset = Msg::default();
    opset.str(1, "").int(2, 17);
    let mut model = Msg::default();
    model
        .int(1, 8) // IR version 8 (ONNX 1.10+)
        .str(2, "uprise")
        .str(3, env!("CARGO_PKG_VERSION"))
        .msg(7, &graph)
        .msg(8, &opset);
    for (k, v) in metadata {
        let mut e = Msg::default();
        e.str(1, k).str(2, v);
        model.msg(14, &e);
    }
    model.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads the fields of one message: `(field, wire, varint or bytes)`.
    fn fields(mut b: &[u8]) -> Vec<(u64, u64, u64, Vec<u8>)> {
        fn varint(b: &mut &[u8]) -> u64 {
            let (mut x, mut s) = (0u64, 0);
            loop {
                let byte = b[0];
                *b = &b[1..];
                x |= ((byte & 0x7f) as u64) << s;
                s += 7;
                if byte & 0x80 == 0 {
                    return x;
                }
            }
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let k = varint(&mut b);
            let (field, wire) = (k >> 3, k & 7);
            match wire {
                VARINT => out.push((field, wire, varint(&mut b), Vec::new())),
                LEN => {
                    let n = varint(&mut b) as usize;
                    out.push((field, wire, 0, b[..n].to_vec()));
                    b = &b[n..];
                }
                FIXED32 => {
                    out.push((field, wire, 0, b[..4].to_vec()));
                    b = &b[4..];
                }
                w => panic!("wire type {w}"),
            }
        }
        out
    }

    #[test]
    fn the_graph_has_the_policys_layers_and_weights() {
        use crate::policy::PolicyMeta;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let actor = crate::mlp::Mlp::new(&[5, 8, 3], Activation::Elu, 1.0, &mut rng);
        let meta = PolicyMeta {
            robot: "go2w".into(),
            wheels: uprise_robot::WheelMode::Active,
            task: uprise_task::TaskConfig::default(),
            iteration: 1,
            robot_fingerprint: None,
        };
        let p = Policy::new(actor, vec![0.5; 5], vec![2.0; 5], meta);
        let bytes = to_onnx(&p, &[("robot".into(), "go2w".into())]);
        let model = fields(&bytes);
        let graph = &model.iter().find(|f| f.0 == 7).expect("graph").3;
        let g = fields(graph);
        let ops: Vec<String> = g
            .iter()
            .filter(|f| f.0 == 1)
            .map(|n| {
                let op = fields(&n.3).into_iter().find(|f| f.0 == 4).unwrap().3;
                String::from_utf8(op).unwrap()
            })
            .collect();
        assert_eq!(ops, ["Sub", "Mul", "Gemm", "Elu", "Gemm"]);
        // The first layer's weights are stored bit for bit.
        let w0 = g
            .iter()
            .filter(|f| f.0 == 5)
            .map(|t| fields(&t.3))
            .find(|t| t.iter().any(|f| f.0 == 8 && f.3 == b"layer0.weight"))
            .expect("layer0.weight");
        let dims: Vec<u64> = w0.iter().filter(|f| f.0 == 1).map(|f| f.2).collect();
        assert_eq!(dims, [5, 8]);
        let raw = &w0.iter().find(|f| f.0 == 9).unwrap().3;
        let want: Vec<u8> = p.actor.params[..40]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        assert_eq!(raw, &want);
        let meta = model.iter().find(|f| f.0 == 14).expect("metadata");
        assert!(fields(&meta.3).iter().any(|f| f.3 == b"go2w"));
    }
}
