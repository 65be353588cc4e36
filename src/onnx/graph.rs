//! Building an ONNX graph: named values with their shapes, initializers (the weights and the
//! tabulated constants), nodes of the standard operator set, and the layers our networks are
//! made of written in those operators (a convolution with its BatchNorm folded in, LayerNorm,
//! exact GELU, bilinear resizing with half-pixel centres, ...).
//!
//! Every value is batched: its first dimension is the graph's dynamic batch, the rest
//! ([`V::dims`]) are fixed by the network's input size, so reshapes write the batch as -1.

use std::collections::{HashMap, HashSet};

use super::proto::{AttributeProto, FLOAT, INT64, NodeProto, TensorProto};

/// A batched value of the graph: `[batch, dims...]`.
#[derive(Clone, Debug)]
pub struct V {
    /// The value's name in the graph.
    pub name: String,
    /// Its shape without the batch dimension.
    pub dims: Vec<usize>,
}

/// An operator's attribute.
pub enum Attr {
    /// An integer.
    Int(&'static str, i64),
    /// A float.
    Float(&'static str, f32),
    /// A string.
    Str(&'static str, &'static str),
    /// A list of integers.
    Ints(&'static str, Vec<i64>),
}

impl Attr {
    fn proto(self) -> AttributeProto {
        let mut a = AttributeProto::default();
        match self {
            Attr::Int(n, i) => (a.name, a.i, a.r#type) = (n.into(), i, 2),
            Attr::Float(n, f) => (a.name, a.f, a.r#type) = (n.into(), f, 1),
            Attr::Str(n, s) => (a.name, a.s, a.r#type) = (n.into(), s.as_bytes().to_vec(), 3),
            Attr::Ints(n, v) => (a.name, a.ints, a.r#type) = (n.into(), v, 7),
        }
        a
    }
}

/// A graph under construction.
#[derive(Default)]
pub struct Graph {
    /// The nodes in topological order (the order they were added).
    pub nodes: Vec<NodeProto>,
    /// Weights and constants.
    pub initializers: Vec<TensorProto>,
    /// Every name given out, and per hint the next suffix to try.
    taken: HashSet<String>,
    next: HashMap<String, usize>,
    /// Small int64 constants (shapes, axes), shared.
    ints: HashMap<Vec<i64>, String>,
    /// Float scalars, shared.
    scalars: HashMap<u32, String>,
}

/// Convolution geometry: stride, padding (top, left, bottom, right), dilation, groups.
#[derive(Clone, Copy)]
pub struct ConvGeometry {
    /// Along height and width.
    pub stride: [usize; 2],
    /// Top, left, bottom, right.
    pub pads: [usize; 4],
    /// Along height and width.
    pub dilation: [usize; 2],
    /// Channel groups.
    pub groups: usize,
}

impl Graph {
    /// A fresh value name from `hint`: `hint` itself, else `hint.1`, `hint.2`, ... (unique
    /// within the graph, whatever names the other hints gave).
    pub fn fresh(&mut self, hint: &str) -> String {
        let n = self.next.entry(hint.to_string()).or_insert(0);
        loop {
            let name = if *n == 0 { hint.to_string() } else { format!("{hint}.{n}") };
            *n += 1;
            if self.taken.insert(name.clone()) {
                return name;
            }
        }
    }

    /// An initializer named from `hint` of shape `dims` (not batched), little-endian `raw`.
    fn initializer(&mut self, hint: &str, dims: &[usize], data_type: i32, raw: Vec<u8>) -> String {
        let name = self.fresh(hint);
        let dims = dims.iter().map(|&d| d as i64).collect();
        self.initializers.push(TensorProto { dims, data_type, name: name.clone(), raw_data: raw });
        name
    }

    /// A float initializer `name` of shape `dims` (not batched).
    pub fn weight(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        assert_eq!(dims.iter().product::<usize>(), data.len(), "{name}: {dims:?} does not hold {} values", data.len());
        self.initializer(name, dims, FLOAT, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// A 1-D int64 constant (shared between nodes).
    pub fn ints(&mut self, values: &[i64]) -> String {
        if let Some(n) = self.ints.get(values) {
            return n.clone();
        }
        let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let name = self.initializer("const.ints", &[values.len()], INT64, raw);
        self.ints.insert(values.to_vec(), name.clone());
        name
    }

    /// A float scalar constant (shared).
    pub fn scalar(&mut self, value: f32) -> String {
        if let Some(n) = self.scalars.get(&value.to_bits()) {
            return n.clone();
        }
        let name = self.initializer("const.scalar", &[], FLOAT, value.to_le_bytes().to_vec());
        self.scalars.insert(value.to_bits(), name.clone());
        name
    }

    /// A node of `op` with one output named from `hint`.
    pub fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<Attr>, hint: &str) -> String {
        let out = self.fresh(hint);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: format!("{op}:{out}"),
            op_type: op.into(),
            attribute: attrs.into_iter().map(Attr::proto).collect(),
            domain: String::new(),
        });
        out
    }

    /// A node of `op` on batched `inputs` whose output has `dims`.
    pub fn op(&mut self, op: &str, inputs: &[&str], attrs: Vec<Attr>, dims: Vec<usize>, hint: &str) -> V {
        V { name: self.node(op, inputs, attrs, hint), dims }
    }

    /// An element-wise operation of `x` with a constant or a value of a broadcastable shape.
    pub fn binary(&mut self, op: &str, x: &V, other: &str) -> V {
        let hint = format!("{}.{}", x.name, op.to_lowercase());
        self.op(op, &[&x.name, other], vec![], x.dims.clone(), &hint)
    }

    /// `x + y` (same shapes).
    pub fn add(&mut self, x: &V, y: &V) -> V {
        assert_eq!(x.dims, y.dims, "add: shapes differ");
        self.binary("Add", x, &y.name)
    }

    /// A one-input element-wise operation (`Relu`, `Sigmoid`, ...).
    pub fn unary(&mut self, op: &str, x: &V) -> V {
        let hint = format!("{}.{}", x.name, op.to_lowercase());
        self.op(op, &[&x.name], vec![], x.dims.clone(), &hint)
    }

    /// `x` reshaped to `[batch, dims...]`.
    pub fn reshape(&mut self, x: &V, dims: &[usize]) -> V {
        assert_eq!(
            x.dims.iter().product::<usize>(),
            dims.iter().product::<usize>(),
            "reshape {:?} to {dims:?}",
            x.dims
        );
        let shape: Vec<i64> = std::iter::once(-1).chain(dims.iter().map(|&d| d as i64)).collect();
        let shape = self.ints(&shape);
        let hint = format!("{}.reshape", x.name);
        self.op("Reshape", &[&x.name, &shape], vec![], dims.to_vec(), &hint)
    }

    /// `x` with its non-batch axes permuted (`perm` indexes [`V::dims`]).
    pub fn transpose(&mut self, x: &V, perm: &[usize]) -> V {
        let full: Vec<i64> = std::iter::once(0).chain(perm.iter().map(|&p| p as i64 + 1)).collect();
        let dims = perm.iter().map(|&p| x.dims[p]).collect();
        let hint = format!("{}.transpose", x.name);
        self.op("Transpose", &[&x.name], vec![Attr::Ints("perm", full)], dims, &hint)
    }

    /// `x[..., start..end, ...]` along non-batch `axis`.
    pub fn slice(&mut self, x: &V, axis: usize, start: usize, end: usize) -> V {
        let (s, e, a) = (self.ints(&[start as i64]), self.ints(&[end as i64]), self.ints(&[axis as i64 + 1]));
        let mut dims = x.dims.clone();
        dims[axis] = end - start;
        let hint = format!("{}.slice", x.name);
        self.op("Slice", &[&x.name, &s, &e, &a], vec![], dims, &hint)
    }

    /// Values concatenated along non-batch `axis`.
    pub fn concat(&mut self, xs: &[V], axis: usize, hint: &str) -> V {
        if xs.len() == 1 {
            return xs[0].clone();
        }
        let mut dims = xs[0].dims.clone();
        dims[axis] = xs.iter().map(|x| x.dims[axis]).sum();
        let names: Vec<&str> = xs.iter().map(|x| x.name.as_str()).collect();
        self.op("Concat", &names, vec![Attr::Int("axis", axis as i64 + 1)], dims, hint)
    }

    /// `x` zero-padded after its end along non-batch axes (`after[i]` for axis i).
    pub fn pad_end(&mut self, x: &V, after: &[usize]) -> V {
        if after.iter().all(|&a| a == 0) {
            return x.clone();
        }
        let rank = x.dims.len() + 1;
        let mut pads = vec![0i64; 2 * rank];
        for (i, &a) in after.iter().enumerate() {
            pads[rank + i + 1] = a as i64;
        }
        let pads = self.ints(&pads);
        let dims = x.dims.iter().zip(after).map(|(d, a)| d + a).collect();
        let hint = format!("{}.pad", x.name);
        self.op("Pad", &[&x.name, &pads], vec![], dims, &hint)
    }

    /// `x` `[B, C, H, W]` reflection-padded by one pixel on every side.
    pub fn reflect_pad1(&mut self, x: &V) -> V {
        let pads = self.ints(&[0, 0, 1, 1, 0, 0, 1, 1]);
        let d = &x.dims;
        let hint = format!("{}.reflect", x.name);
        self.op("Pad", &[&x.name, &pads], vec![Attr::Str("mode", "reflect")], vec![d[0], d[1] + 2, d[2] + 2], &hint)
    }

    /// `x` rolled by `by` positions along non-batch `axis` (`torch.roll`): a slice and a
    /// concatenation (ONNX has no roll).
    pub fn roll(&mut self, x: &V, axis: usize, by: i64) -> V {
        let n = x.dims[axis] as i64;
        let k = by.rem_euclid(n) as usize;
        if k == 0 {
            return x.clone();
        }
        let n = n as usize;
        // roll by k: out[i] = x[i - k], so the last k entries come first.
        let tail = self.slice(x, axis, n - k, n);
        let head = self.slice(x, axis, 0, n - k);
        let hint = format!("{}.roll", x.name);
        self.concat(&[tail, head], axis, &hint)
    }

    /// A 2-D convolution of `x` `[B, Cin, H, W]` with `weight` `[Cout, Cin/groups, kh, kw]`
    /// and an optional bias.
    pub fn conv(
        &mut self,
        x: &V,
        name: &str,
        weight: (&[f32], [usize; 4]),
        bias: Option<&[f32]>,
        g: ConvGeometry,
    ) -> V {
        let [co, _, kh, kw] = weight.1;
        let w = self.weight(&format!("{name}.weight"), &weight.1, weight.0);
        let mut inputs = vec![x.name.clone(), w];
        if let Some(b) = bias {
            inputs.push(self.weight(&format!("{name}.bias"), &[co], b));
        }
        let out = |size: usize, k: usize, i: usize| {
            (size + g.pads[i] + g.pads[i + 2] - g.dilation[i] * (k - 1) - 1) / g.stride[i] + 1
        };
        let dims = vec![co, out(x.dims[1], kh, 0), out(x.dims[2], kw, 1)];
        let attrs = vec![
            Attr::Ints("kernel_shape", vec![kh as i64, kw as i64]),
            Attr::Ints("strides", g.stride.iter().map(|&s| s as i64).collect()),
            Attr::Ints("pads", vec![g.pads[0] as i64, g.pads[1] as i64, g.pads[2] as i64, g.pads[3] as i64]),
            Attr::Ints("dilations", g.dilation.iter().map(|&d| d as i64).collect()),
            Attr::Int("group", g.groups as i64),
        ];
        let names: Vec<&str> = inputs.iter().map(|s| s.as_str()).collect();
        self.op("Conv", &names, attrs, dims, name)
    }

    /// `x [..., in] · weight [in, out] (+ bias)`: a fully connected layer on the last axis.
    pub fn linear(&mut self, x: &V, name: &str, weight: (&[f32], [usize; 2]), bias: Option<&[f32]>) -> V {
        let [i, o] = weight.1;
        assert_eq!(*x.dims.last().expect("a vector axis"), i, "{name}: input size");
        let w = self.weight(&format!("{name}.weight"), &[i, o], weight.0);
        let mut dims = x.dims.clone();
        *dims.last_mut().expect("a vector axis") = o;
        let y = self.op("MatMul", &[&x.name, &w], vec![], dims, name);
        match bias {
            Some(b) => {
                let b = self.weight(&format!("{name}.bias"), &[o], b);
                self.binary("Add", &y, &b)
            }
            None => y,
        }
    }

    /// LayerNorm over the last axis (opset 17's `LayerNormalization`).
    pub fn layer_norm(&mut self, x: &V, name: &str, gamma: &[f32], beta: &[f32], eps: f64) -> V {
        let c = *x.dims.last().expect("a vector axis");
        let g = self.weight(&format!("{name}.weight"), &[c], gamma);
        let b = self.weight(&format!("{name}.bias"), &[c], beta);
        self.op(
            "LayerNormalization",
            &[&x.name, &g, &b],
            vec![Attr::Int("axis", -1), Attr::Float("epsilon", eps as f32)],
            x.dims.clone(),
            name,
        )
    }

    /// Exact GELU, `x/2 (1 + erf(x/√2))`, in the form ONNX Runtime fuses into one kernel.
    pub fn gelu(&mut self, x: &V) -> V {
        let sqrt2 = self.scalar(std::f32::consts::SQRT_2);
        let (one, half) = (self.scalar(1.0), self.scalar(0.5));
        let t = self.binary("Div", x, &sqrt2);
        let t = self.unary("Erf", &t);
        let t = self.binary("Add", &t, &one);
        let t = self.binary("Mul", x, &t.name);
        self.binary("Mul", &t, &half)
    }

    /// `[batch, dims[..k]]` of `x` as an int64 value (the leading dimensions, batch
    /// included: `Resize`'s sizes, an `Expand` over the batch).
    pub fn leading_shape(&mut self, x: &V, k: usize) -> String {
        let hint = format!("{}.shape", x.name);
        let shape = self.node("Shape", &[&x.name], vec![], &hint);
        let (s, e) = (self.ints(&[0]), self.ints(&[k as i64 + 1]));
        let hint = format!("{}.lead", x.name);
        self.node("Slice", &[&shape, &s, &e], vec![], &hint)
    }

    /// Bilinear resize of `x` `[B, C, h, w]` to `[B, C, height, width]` with half-pixel
    /// centres (PyTorch's `align_corners=False`, burn's and [`crate::ops::resize`]'s).
    pub fn resize(&mut self, x: &V, height: usize, width: usize) -> V {
        if (x.dims[1], x.dims[2]) == (height, width) {
            return x.clone();
        }
        self.resize_mode(x, height, width, "linear")
    }

    /// Nearest-neighbour resize (PyTorch's `mode="nearest"`: source index `floor(dst * in / out)`).
    pub fn resize_nearest(&mut self, x: &V, height: usize, width: usize) -> V {
        self.resize_mode(x, height, width, "nearest")
    }

    fn resize_mode(&mut self, x: &V, height: usize, width: usize, mode: &'static str) -> V {
        let lead = self.leading_shape(x, 1);
        let hw = self.ints(&[height as i64, width as i64]);
        let hint = format!("{}.sizes", x.name);
        let sizes = self.node("Concat", &[&lead, &hw], vec![Attr::Int("axis", 0)], &hint);
        let attrs = if mode == "linear" {
            vec![Attr::Str("mode", "linear"), Attr::Str("coordinate_transformation_mode", "half_pixel")]
        } else {
            vec![
                Attr::Str("mode", "nearest"),
                Attr::Str("coordinate_transformation_mode", "asymmetric"),
                Attr::Str("nearest_mode", "floor"),
            ]
        };
        let hint = format!("{}.resize", x.name);
        self.op("Resize", &[&x.name, "", "", &sizes], attrs, vec![x.dims[0], height, width], &hint)
    }
}

/// The bilinear resize from `n_in` to `n_out` samples as a matrix `[n_out, n_in]` (row `o`
/// holds the two weights of output sample `o`): [`crate::ops::resize::taps`], the forward's
/// own half-pixel taps.
pub fn resize_matrix(n_in: usize, n_out: usize) -> Vec<f32> {
    let mut m = vec![0.0; n_out * n_in];
    for (o, (i0, i1, w)) in crate::ops::resize::taps(n_in, n_out).into_iter().enumerate() {
        m[o * n_in + i0] += 1.0 - w;
        m[o * n_in + i1] += w;
    }
    m
}

/// Adaptive average pooling from `n_in` to `n_out` bins as a matrix `[n_out, n_in]`: bin `o`
/// averages `floor(o n_in / n_out) .. ceil((o + 1) n_in / n_out)` (PyTorch's bins). With
/// `transposed`, the matrix `[n_in, n_out]` (for a product on the right).
pub fn pool_matrix(n_in: usize, n_out: usize, transposed: bool) -> Vec<f32> {
    let mut m = vec![0.0; n_out * n_in];
    for o in 0..n_out {
        let (s, e) = (o * n_in / n_out, ((o + 1) * n_in).div_ceil(n_out));
        for i in s..e {
            m[if transposed { i * n_out + o } else { o * n_in + i }] = 1.0 / (e - s) as f32;
        }
    }
    m
}
