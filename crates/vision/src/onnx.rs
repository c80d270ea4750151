//! ONNX export of wayguard's own fixed architecture (burn has no exporter), so the network runs
//! in ONNX Runtime on desktops and phones, which is 4-6x faster than `flex` on a CPU
//! (../shared/reference/frameworks.md). The protobuf is written directly (field numbers from
//! onnx.proto3, opset 17, IR version 8); batch norms are folded into the convolutions first, so
//! the graph holds only Conv, activations, pooling, Resize, Concat, Expand, Reshape, Mul, Add.
//!
//! The graph is exported for one fixed input size (batch 1), because every Resize carries the
//! exact output size that the odd feature-map sizes need (e.g. 65 rows at stride 4 of 260).
//! Outputs: `semantic` [1, classes, H, W] logits, `center` [1, 1, H, W] logits, `offsets`
//! [1, 2, H, W] (divided by the offset scale), the same tensors as `PanopticNet::forward`.
//! `scripts/check_onnx.py` runs the file in ONNX Runtime and compares it with
//! `wayguard vision dump-outputs` (see docs/cli.md).

use crate::model::PanopticNet;
use crate::model::backbone::InvertedResidual;
use crate::model::heads::{Aspp, InstanceTower, LrAsppLite, SemanticPath};
use crate::model::layers::{Activation, ConvBnAct, DsConv, Eca, SqueezeExcite};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv1d, Conv2d};

/// Minimal protobuf writer: varints and length-delimited fields are all ONNX needs.
#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire: u8) {
        self.varint(((field as u64) << 3) | wire as u64);
    }
    fn int(&mut self, field: u32, v: i64) {
        self.key(field, 0);
        self.varint(v as u64);
    }
    fn bytes(&mut self, field: u32, b: &[u8]) {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn string(&mut self, field: u32, s: &str) {
        self.bytes(field, s.as_bytes());
    }
    fn message(&mut self, field: u32, m: Pb) {
        self.bytes(field, &m.0);
    }
    fn float(&mut self, field: u32, v: f32) {
        self.key(field, 5);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
}

enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

fn attribute(name: &str, a: &Attr) -> Pb {
    // AttributeProto: name 1, f 2, i 3, s 4, ints 8, type 20 (FLOAT 1, INT 2, STRING 3, INTS 7).
    let mut m = Pb::default();
    m.string(1, name);
    match a {
        Attr::Float(f) => {
            m.float(2, *f);
            m.int(20, 1);
        }
        Attr::Int(i) => {
            m.int(3, *i);
            m.int(20, 2);
        }
        Attr::Str(s) => {
            m.bytes(4, s.as_bytes());
            m.int(20, 3);
        }
        Attr::Ints(v) => {
            for i in v {
                m.int(8, *i);
            }
            m.int(20, 7);
        }
    }
    m
}

/// Tensor sizes are tracked per value name so that every Resize and Expand knows its target.
struct Graph {
    nodes: Vec<Pb>,
    initializers: Vec<Pb>,
    shapes: std::collections::HashMap<String, [usize; 3]>,
    counter: usize,
}

impl Graph {
    fn fresh(&mut self, hint: &str) -> String {
        self.counter += 1;
        format!("{hint}_{}", self.counter)
    }

    fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        attrs: &[(&str, Attr)],
        shape: [usize; 3],
    ) -> String {
        let out = self.fresh(&op.to_lowercase());
        let mut n = Pb::default();
        for i in inputs {
            n.string(1, i);
        }
        n.string(2, &out);
        n.string(3, &out);
        n.string(4, op);
        for (name, a) in attrs {
            n.message(5, attribute(name, a));
        }
        self.nodes.push(n);
        self.shapes.insert(out.clone(), shape);
        out
    }

    fn shape(&self, v: &str) -> [usize; 3] {
        self.shapes[v]
    }

    fn init_f32(&mut self, hint: &str, dims: &[usize], data: &[f32]) -> String {
        let name = self.fresh(hint);
        // TensorProto: dims 1, data_type 2 (FLOAT = 1), name 8, raw_data 9.
        let mut t = Pb::default();
        for &d in dims {
            t.int(1, d as i64);
        }
        t.int(2, 1);
        t.string(8, &name);
        let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        t.bytes(9, &raw);
        self.initializers.push(t);
        name
    }

    fn init_i64(&mut self, hint: &str, data: &[i64]) -> String {
        let name = self.fresh(hint);
        let mut t = Pb::default();
        t.int(1, data.len() as i64);
        t.int(2, 7);
        t.string(8, &name);
        let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        t.bytes(9, &raw);
        self.initializers.push(t);
        name
    }

    fn conv2d(&mut self, c: &Conv2d, x: &str) -> String {
        let w: Vec<f32> = c
            .weight
            .val()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("floats");
        let [out, per_group, kh, kw] = c.weight.dims();
        let wn = self.init_f32("w", &[out, per_group, kh, kw], &w);
        let bn = c.bias.as_ref().map(|b| {
            let v: Vec<f32> = b
                .val()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("floats");
            self.init_f32("b", &[out], &v)
        });
        let [_, h, wd] = self.shape(x);
        let (top, left, bottom, right) = match c.padding {
            PaddingConfig2d::Explicit(t, l, b, r) => (t, l, b, r),
            PaddingConfig2d::Valid => (0, 0, 0, 0),
            PaddingConfig2d::Same => ((kh - 1) / 2, (kw - 1) / 2, kh / 2, kw / 2),
        };
        let out_h = (h + top + bottom - c.dilation[0] * (kh - 1) - 1) / c.stride[0] + 1;
        let out_w = (wd + left + right - c.dilation[1] * (kw - 1) - 1) / c.stride[1] + 1;
        let mut inputs = vec![x, wn.as_str()];
        if let Some(b) = &bn {
            inputs.push(b.as_str());
        }
        self.node(
            "Conv",
            &inputs,
            &[
                ("kernel_shape", Attr::Ints(vec![kh as i64, kw as i64])),
                (
                    "strides",
                    Attr::Ints(c.stride.iter().map(|&s| s as i64).collect()),
                ),
                (
                    "dilations",
                    Attr::Ints(c.dilation.iter().map(|&s| s as i64).collect()),
                ),
                (
                    "pads",
                    Attr::Ints(vec![top as i64, left as i64, bottom as i64, right as i64]),
                ),
                ("group", Attr::Int(c.groups as i64)),
            ],
            [out, out_h, out_w],
        )
    }

    fn activation(&mut self, a: Activation, x: &str) -> String {
        let s = self.shape(x);
        match a {
            Activation::Identity => x.to_owned(),
            Activation::Relu => self.node("Relu", &[x], &[], s),
            Activation::HardSwish => self.node("HardSwish", &[x], &[], s),
        }
    }

    fn conv_bn_act(&mut self, m: &ConvBnAct, x: &str) -> String {
        debug_assert!(m.folded, "export folds batch norms first");
        let y = self.conv2d(&m.conv, x);
        self.activation(m.activation, &y)
    }

    fn ds_conv(&mut self, m: &DsConv, x: &str) -> String {
        let y = self.conv_bn_act(&m.depthwise, x);
        self.conv_bn_act(&m.pointwise, &y)
    }

    fn binary(&mut self, op: &str, a: &str, b: &str) -> String {
        let (sa, sb) = (self.shape(a), self.shape(b));
        let s = [sa[0].max(sb[0]), sa[1].max(sb[1]), sa[2].max(sb[2])];
        self.node(op, &[a, b], &[], s)
    }

    fn global_pool(&mut self, x: &str) -> String {
        let [c, _, _] = self.shape(x);
        self.node("GlobalAveragePool", &[x], &[], [c, 1, 1])
    }

    fn squeeze_excite(&mut self, m: &SqueezeExcite, x: &str) -> String {
        let p = self.global_pool(x);
        let s = self.conv2d(&m.fc1, &p);
        let s = self.activation(Activation::Relu, &s);
        let s = self.conv2d(&m.fc2, &s);
        let shape = self.shape(&s);
        let s = self.node(
            "HardSigmoid",
            &[&s],
            &[
                ("alpha", Attr::Float(1.0 / 6.0)),
                ("beta", Attr::Float(0.5)),
            ],
            shape,
        );
        self.binary("Mul", x, &s)
    }

    fn eca(&mut self, m: &Eca, x: &str) -> String {
        let [c, _, _] = self.shape(x);
        let p = self.global_pool(x);
        let to_seq = self.init_i64("shape", &[1, 1, c as i64]);
        let seq = self.node("Reshape", &[&p, &to_seq], &[], [1, 1, c]);
        let s = self.conv1d(&m.conv, &seq, c);
        let s = self.node("Sigmoid", &[&s], &[], [1, 1, c]);
        let back = self.init_i64("shape", &[1, c as i64, 1, 1]);
        let s = self.node("Reshape", &[&s, &back], &[], [c, 1, 1]);
        self.binary("Mul", x, &s)
    }

    fn conv1d(&mut self, c: &Conv1d, x: &str, length: usize) -> String {
        let w: Vec<f32> = c
            .weight
            .val()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("floats");
        let [out, inp, k] = c.weight.dims();
        let wn = self.init_f32("w", &[out, inp, k], &w);
        let pad = (k - 1) / 2;
        self.node(
            "Conv",
            &[x, &wn],
            &[
                ("kernel_shape", Attr::Ints(vec![k as i64])),
                ("pads", Attr::Ints(vec![pad as i64, pad as i64])),
            ],
            [1, out, length],
        )
    }

    fn resize(&mut self, x: &str, h: usize, w: usize) -> String {
        let [c, xh, xw] = self.shape(x);
        if (xh, xw) == (h, w) {
            return x.to_owned();
        }
        let sizes = self.init_i64("sizes", &[1, c as i64, h as i64, w as i64]);
        // Bilinear with half-pixel centres = PyTorch/burn `align_corners = false`.
        self.node(
            "Resize",
            &[x, "", "", &sizes],
            &[
                ("mode", Attr::Str("linear")),
                ("coordinate_transformation_mode", Attr::Str("half_pixel")),
            ],
            [c, h, w],
        )
    }

    fn concat(&mut self, xs: &[&str]) -> String {
        let shapes: Vec<[usize; 3]> = xs.iter().map(|x| self.shape(x)).collect();
        let c = shapes.iter().map(|s| s[0]).sum();
        self.node(
            "Concat",
            xs,
            &[("axis", Attr::Int(1))],
            [c, shapes[0][1], shapes[0][2]],
        )
    }

    fn inverted_residual(&mut self, m: &InvertedResidual, x: &str) -> String {
        let mut y = match &m.expand {
            Some(e) => self.conv_bn_act(e, x),
            None => x.to_owned(),
        };
        y = self.conv_bn_act(&m.depthwise, &y);
        if let Some(se) = &m.squeeze_excite {
            y = self.squeeze_excite(se, &y);
        }
        y = self.conv_bn_act(&m.project, &y);
        if m.residual {
            self.binary("Add", &y, x)
        } else {
            y
        }
    }

    fn aspp(&mut self, m: &Aspp, x: &str) -> String {
        let [_, h, w] = self.shape(x);
        let mut branches = vec![self.conv_bn_act(&m.branch_1x1, x)];
        for b in &m.atrous {
            branches.push(self.conv_bn_act(b, x));
        }
        let p = self.global_pool(x);
        let p = self.conv_bn_act(&m.pooling, &p);
        let [c, _, _] = self.shape(&p);
        let target = self.init_i64("shape", &[1, c as i64, h as i64, w as i64]);
        branches.push(self.node("Expand", &[&p, &target], &[], [c, h, w]));
        let refs: Vec<&str> = branches.iter().map(String::as_str).collect();
        let cat = self.concat(&refs);
        // Dropout is the identity at inference.
        self.conv_bn_act(&m.project, &cat)
    }

    fn semantic(&mut self, m: &SemanticPath, c2: &str, c3: &str, c4: &str, c5: &str) -> String {
        let a = self.aspp(&m.aspp, c5);
        let p5 = self.conv_bn_act(&m.laterals[3], &a);
        let top_down = |g: &mut Self, coarse: &str, lateral: &str| {
            let [_, h, w] = g.shape(lateral);
            let up = g.resize(coarse, h, w);
            g.binary("Add", lateral, &up)
        };
        let l4 = self.conv_bn_act(&m.laterals[2], c4);
        let p4 = top_down(self, &p5, &l4);
        let l3 = self.conv_bn_act(&m.laterals[1], c3);
        let p3 = top_down(self, &p4, &l3);
        let l2 = self.conv_bn_act(&m.laterals[0], c2);
        let p2 = top_down(self, &p3, &l2);
        let mut x = self.ds_conv(&m.smooth_p2, &p2);
        for b in &m.head {
            x = self.ds_conv(b, &x);
        }
        self.conv2d(&m.classifier, &x)
    }

    fn lraspp(&mut self, m: &LrAsppLite, x: &str) -> String {
        let p = self.global_pool(x);
        let g = self.conv2d(&m.scale, &p);
        let shape = self.shape(&g);
        let g = self.node("Sigmoid", &[&g], &[], shape);
        let y = self.conv_bn_act(&m.cbr, x);
        self.binary("Mul", &y, &g)
    }

    fn instance(&mut self, m: &InstanceTower, c3: &str, c4: &str) -> (String, String) {
        let mut x = self.lraspp(&m.lraspp, c4);
        for b in &m.context {
            let y = self.ds_conv(b, &x);
            x = self.binary("Add", &x, &y);
        }
        let [_, h, w] = self.shape(c3);
        let up = self.resize(&x, h, w);
        let proj = self.conv_bn_act(&m.project_c3, c3);
        let cat = self.concat(&[&up, &proj]);
        let x = self.ds_conv(&m.fuse, &cat);
        let x = self.eca(&m.eca, &x);
        let ct = self.ds_conv(&m.center_tower, &x);
        let center = self.conv2d(&m.center, &ct);
        let ot = self.ds_conv(&m.offset_tower, &x);
        let offsets = self.conv2d(&m.offset, &ot);
        (center, offsets)
    }
}

fn value_info(name: &str, dims: [usize; 4]) -> Pb {
    // ValueInfoProto{name 1, type 2}; TypeProto{tensor_type 1}; Tensor{elem_type 1, shape 2};
    // TensorShapeProto{dim 1}; Dimension{dim_value 1}.
    let mut shape = Pb::default();
    for d in dims {
        let mut dim = Pb::default();
        dim.int(1, d as i64);
        shape.message(1, dim);
    }
    let mut tensor = Pb::default();
    tensor.int(1, 1);
    tensor.message(2, shape);
    let mut ty = Pb::default();
    ty.message(1, tensor);
    let mut v = Pb::default();
    v.string(1, name);
    v.message(2, ty);
    v
}

/// The ONNX model bytes of `net` (batch norms are folded here) for a `height` x `width` input.
pub fn export(net: PanopticNet, height: usize, width: usize) -> Vec<u8> {
    let net = net.fold_batch_norms();
    let mut g = Graph {
        nodes: Vec::new(),
        initializers: Vec::new(),
        shapes: Default::default(),
        counter: 0,
    };
    g.shapes.insert("image".into(), [3, height, width]);
    let b = &net.backbone;
    let mut x = g.conv_bn_act(&b.stem, "image");
    let mut taps = Vec::new();
    for (i, block) in b.blocks.iter().enumerate() {
        x = g.inverted_residual(block, &x);
        if [3, 6, 12].contains(&(i + 1)) {
            taps.push(x.clone());
        }
    }
    let c5 = g.conv_bn_act(&b.last, &x);
    let logits = g.semantic(&net.semantic, &taps[0], &taps[1], &taps[2], &c5);
    let (center, offsets) = g.instance(&net.instance, &taps[1], &taps[2]);
    let classes = g.shape(&logits)[0];
    let mut outputs = Vec::new();
    for (name, v, c) in [
        ("semantic", logits, classes),
        ("center", center, 1),
        ("offsets", offsets, 2),
    ] {
        let up = g.resize(&v, height, width);
        // Rename through Identity so the graph outputs carry stable names.
        let mut n = Pb::default();
        n.string(1, &up);
        n.string(2, name);
        n.string(3, name);
        n.string(4, "Identity");
        g.nodes.push(n);
        outputs.push(value_info(name, [1, c, height, width]));
    }

    let mut graph = Pb::default();
    for n in g.nodes {
        graph.message(1, n);
    }
    graph.string(2, "wayguard_panoptic");
    for t in g.initializers {
        graph.message(5, t);
    }
    graph.message(11, value_info("image", [1, 3, height, width]));
    for o in outputs {
        graph.message(12, o);
    }
    let mut model = Pb::default();
    model.int(1, 8);
    model.string(2, "wayguard");
    model.string(3, env!("CARGO_PKG_VERSION"));
    model.message(7, graph);
    let mut opset = Pb::default();
    opset.string(1, "");
    opset.int(2, 17);
    model.message(8, opset);
    model.0
}

/// The ONNX bytes and a check file (safetensors: a seeded random `image` and the `semantic`,
/// `center`, `offsets` that wayguard's folded network computes for it), which
/// `scripts/check_onnx.py` compares with ONNX Runtime's outputs.
pub fn export_with_check(
    net: PanopticNet,
    height: usize,
    width: usize,
) -> Result<(Vec<u8>, Vec<u8>), safetensors::SafeTensorError> {
    use burn::tensor::{Distribution, Tensor};
    let device = net.backbone.stem.conv.weight.device();
    device.seed(0);
    let image = Tensor::<4>::random(
        [1, 3, height, width],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let out = net.clone().fold_batch_norms().forward(image.clone(), false);
    let onnx = export(net, height, width);
    let data: Vec<(String, Vec<usize>, Vec<u8>)> = [
        ("image", image),
        ("semantic", out.semantic),
        ("center", out.center),
        ("offsets", out.offsets),
    ]
    .into_iter()
    .map(|(name, t)| {
        let dims = t.dims().to_vec();
        let v: Vec<f32> = t
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("floats");
        (
            name.to_owned(),
            dims,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        )
    })
    .collect();
    let views = data
        .iter()
        .map(|(n, d, b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, d.clone(), b)
                .map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((onnx, safetensors::serialize(views, None)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;
    use burn::tensor::Device;

    /// Reads the top-level fields of a protobuf message: (field number, payload bytes) for
    /// length-delimited fields, enough to check the structure we wrote.
    fn fields(mut b: &[u8]) -> Vec<(u32, Vec<u8>)> {
        let mut out = Vec::new();
        let varint = |b: &mut &[u8]| {
            let (mut v, mut shift) = (0u64, 0);
            loop {
                let byte = b[0];
                *b = &b[1..];
                v |= ((byte & 0x7f) as u64) << shift;
                shift += 7;
                if byte < 0x80 {
                    return v;
                }
            }
        };
        while !b.is_empty() {
            let key = varint(&mut b);
            let (field, wire) = ((key >> 3) as u32, key & 7);
            match wire {
                0 => {
                    varint(&mut b);
                }
                5 => b = &b[4..],
                2 => {
                    let n = varint(&mut b) as usize;
                    out.push((field, b[..n].to_vec()));
                    b = &b[n..];
                }
                other => panic!("unexpected wire type {other}"),
            }
        }
        out
    }

    #[test]
    fn export_has_the_graph_outputs_and_every_weight() {
        let device = Device::flex();
        let net = ModelConfig::tiny().init(&device);
        let bytes = export(net, 66, 130);
        let model = fields(&bytes);
        let graph = &model.iter().find(|(f, _)| *f == 7).expect("graph").1;
        let g = fields(graph);
        let names = |field: u32| -> Vec<String> {
            g.iter()
                .filter(|(f, _)| *f == field)
                .map(|(_, m)| {
                    let inner = fields(m);
                    String::from_utf8(inner.iter().find(|(f, _)| *f == 1).unwrap().1.clone())
                        .unwrap()
                })
                .collect()
        };
        assert_eq!(names(12), vec!["semantic", "center", "offsets"]);
        assert_eq!(names(11), vec!["image"]);
        let nodes = g.iter().filter(|(f, _)| *f == 1).count();
        let initializers = g.iter().filter(|(f, _)| *f == 5).count();
        assert!(nodes > 100, "{nodes}");
        // Every conv has a weight and (after folding) a bias; plus reshape/resize constants.
        assert!(
            initializers > nodes / 3,
            "{initializers} initializers for {nodes} nodes"
        );
        let opset = &model.iter().find(|(f, _)| *f == 8).expect("opset").1;
        assert!(!opset.is_empty());
    }
}
