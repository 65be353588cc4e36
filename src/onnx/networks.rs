//! Our networks written as ONNX graphs, module by module from the crate's own description
//! (no tracing): the Swin encoder, ResNets, ViT/DeiT, DCMNet, the U-Net decoder and the pose
//! network, each exactly the forward pass of `crate::model` in eval mode.
//!
//! Where an exact leaner form exists it is the one written: BatchNorm folded into the
//! convolution before it, the attention scale folded into the query projection, and DCMNet's
//! 3x3 bottleneck of resized maps computed as swindepth's own forward does
//! ([`crate::ops::resize_conv`]), its channel products before the upsampling
//! (`resized_conv3x3`).

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, LayerNorm, Linear, PaddingConfig2d};
use burn::tensor::Tensor;

use super::graph::{Attr, ConvGeometry, Graph, V, pool_matrix, resize_matrix};
use crate::model::dcmnet::{ConvModule, DcmNet, Top};
use crate::model::network::{Decoder, DepthNet, Encoder, PoseNet};
use crate::model::pose::POSE_FRAMES;
use crate::model::resnet::{ResBlock, ResnetEncoder};
use crate::model::swin::{Block, LN_EPS, PatchMerging, SwinEncoder, shift_mask};
use crate::model::unet::{Conv3x3, UnetDecoder};
use crate::model::vit::{VIT_LN_EPS, VitBlock, VitEncoder};

/// A tensor's values (float32).
fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("float32 values")
}

fn param<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    vals(p.val())
}

/// A convolution's geometry from burn's module.
fn geometry(conv: &Conv2d) -> ConvGeometry {
    let pads = match conv.padding {
        PaddingConfig2d::Valid => [0; 4],
        PaddingConfig2d::Explicit(t, l, b, r) => [t, l, b, r],
        PaddingConfig2d::Same => unreachable!("no network of crate::model pads a convolution with Same"),
    };
    ConvGeometry { stride: conv.stride, pads, dilation: conv.dilation, groups: conv.groups }
}

/// The eval-mode BatchNorm as `y = x * scale + shift` per channel (f64).
fn bn_affine(bn: &BatchNorm) -> (Vec<f64>, Vec<f64>) {
    let (gamma, beta) = (param(&bn.gamma), param(&bn.beta));
    let (mean, var) = (vals(bn.running_mean.value()), vals(bn.running_var.value()));
    let scale: Vec<f64> = gamma.iter().zip(&var).map(|(&g, &v)| g as f64 / (v as f64 + bn.epsilon).sqrt()).collect();
    let shift = beta.iter().zip(&mean).zip(&scale).map(|((&b, &m), &s)| b as f64 - m as f64 * s).collect();
    (scale, shift)
}

/// A convolution (and the BatchNorm after it, folded into its weights and bias).
fn conv(g: &mut Graph, x: &V, name: &str, c: &Conv2d, bn: Option<&BatchNorm>) -> V {
    let dims: [usize; 4] = c.weight.dims();
    let mut w = param(&c.weight);
    let mut bias: Option<Vec<f32>> = c.bias.as_ref().map(param);
    if let Some(bn) = bn {
        let (scale, shift) = bn_affine(bn);
        let per = w.len() / dims[0];
        for (o, chunk) in w.chunks_mut(per).enumerate() {
            chunk.iter_mut().for_each(|v| *v = (*v as f64 * scale[o]) as f32);
        }
        let b0 = bias.unwrap_or_else(|| vec![0.0; dims[0]]);
        bias = Some((0..dims[0]).map(|o| (b0[o] as f64 * scale[o] + shift[o]) as f32).collect());
    }
    g.conv(x, name, (&w, dims), bias.as_deref(), geometry(c))
}

fn conv_module(g: &mut Graph, x: &V, name: &str, m: &ConvModule) -> V {
    let y = conv(g, x, name, &m.conv, Some(&m.bn));
    g.unary("Relu", &y)
}

fn linear(g: &mut Graph, x: &V, name: &str, l: &Linear) -> V {
    let dims: [usize; 2] = l.weight.dims();
    g.linear(x, name, (&param(&l.weight), dims), l.bias.as_ref().map(param).as_deref())
}

fn layer_norm(g: &mut Graph, x: &V, name: &str, ln: &LayerNorm, eps: f64) -> V {
    let gamma = param(&ln.gamma);
    let beta = ln.beta.as_ref().map(param).unwrap_or_else(|| vec![0.0; gamma.len()]);
    g.layer_norm(x, name, &gamma, &beta, eps)
}

/// `(x - mean) / std` with per-channel constants `[3, 1, 1]`, or one value for all.
fn normalise(g: &mut Graph, x: &V, mean: [f32; 3], std: [f32; 3]) -> V {
    let (m, s) = if mean.iter().all(|&v| v == mean[0]) && std.iter().all(|&v| v == std[0]) {
        (g.scalar(mean[0]), g.scalar(std[0]))
    } else {
        (g.weight("input.mean", &[3, 1, 1], &mean), g.weight("input.std", &[3, 1, 1], &std))
    };
    let y = g.binary("Sub", x, &m);
    g.binary("Div", &y, &s)
}

/// The columns `part * n .. (part + 1) * n` of a row-major `[rows, cols]` matrix, times `scale`.
fn columns(w: &[f32], cols: usize, part: usize, n: usize, scale: f32) -> Vec<f32> {
    w.chunks(cols).flat_map(|row| row[part * n..(part + 1) * n].iter().map(move |v| v * scale)).collect()
}

/// Multi-head attention's query, key and value projections of `y` from a fused `qkv` layer
/// (`[in, 3C]`, columns in (q, k, v) order), the query scaled by `head_dim^-1/2`.
fn qkv_projections(g: &mut Graph, y: &V, name: &str, qkv: &Linear, heads: usize) -> [V; 3] {
    let [i, c3] = qkv.weight.dims();
    let c = c3 / 3;
    let scale = ((c / heads) as f64).powf(-0.5) as f32;
    let w = param(&qkv.weight);
    let b = qkv.bias.as_ref().map(param);
    std::array::from_fn(|part| {
        let s = if part == 0 { scale } else { 1.0 };
        let wp = columns(&w, c3, part, c, s);
        let bp = b.as_ref().map(|b| b[part * c..(part + 1) * c].iter().map(|v| v * s).collect::<Vec<_>>());
        let label = ["q", "k", "v"][part];
        g.linear(y, &format!("{name}.{label}"), (&wp, [i, c]), bp.as_deref())
    })
}

/// `softmax(q kᵀ + biases) v` per head: `q`, `v` `[..., N, d]`, `kt` `[..., d, N]`, each
/// of `biases` broadcast onto the logits `[..., N, N]`.
fn attention(g: &mut Graph, q: &V, kt: &V, v: &V, biases: &[&str], name: &str) -> V {
    let mut logits = q.dims.clone();
    *logits.last_mut().expect("token axes") = q.dims[q.dims.len() - 2];
    let mut attn = g.op("MatMul", &[&q.name, &kt.name], vec![], logits, &format!("{name}.logits"));
    for b in biases {
        attn = g.binary("Add", &attn, b);
    }
    let attn =
        g.op("Softmax", &[&attn.name], vec![Attr::Int("axis", -1)], attn.dims.clone(), &format!("{name}.softmax"));
    g.op("MatMul", &[&attn.name, &v.name], vec![], v.dims.clone(), &format!("{name}.out"))
}

/// The Transformer block's second half: `x + fc2(gelu(fc1(norm(x))))`.
fn mlp_residual(g: &mut Graph, x: &V, name: &str, norm: &LayerNorm, fc: [&Linear; 2], eps: f64) -> V {
    let m = layer_norm(g, x, &format!("{name}.norm2"), norm, eps);
    let m = linear(g, &m, &format!("{name}.mlp.fc1"), fc[0]);
    let m = g.gelu(&m);
    let m = linear(g, &m, &format!("{name}.mlp.fc2"), fc[1]);
    g.add(x, &m)
}

// --- Swin ---

/// One Swin block on `x` `[h, w, C]`; `mask` the stage's shift mask `[nW, 1, N, N]`.
fn swin_block(g: &mut Graph, x: &V, name: &str, b: &Block, mask: &str) -> V {
    let [h, w, c] = [x.dims[0], x.dims[1], x.dims[2]];
    let win = b.window_size;
    let heads = b.attn.num_heads;
    let (hd, n) = (c / heads, win * win);
    let (hp, wp) = (h.div_ceil(win) * win, w.div_ceil(win) * win);
    let (nh, nw) = (hp / win, wp / win);
    let y = layer_norm(g, x, &format!("{name}.norm1"), &b.norm1, LN_EPS);
    let mut y = g.pad_end(&y, &[hp - h, wp - w, 0]);
    let shift = if b.shifted { win / 2 } else { 0 };
    if shift > 0 {
        y = g.roll(&y, 0, -(shift as i64));
        y = g.roll(&y, 1, -(shift as i64));
    }
    let [q, k, v] = qkv_projections(g, &y, &format!("{name}.attn"), &b.attn.qkv, heads);
    // [hp, wp, C] -> [nh, win, nw, win, heads, hd] -> windows x heads.
    let mut split = |t: &V, perm: [usize; 6], dims: [usize; 4]| {
        let t = g.reshape(t, &[nh, win, nw, win, heads, hd]);
        let t = g.transpose(&t, &perm);
        g.reshape(&t, &dims)
    };
    let q = split(&q, [0, 2, 4, 1, 3, 5], [nh * nw, heads, n, hd]);
    let kt = split(&k, [0, 2, 4, 5, 1, 3], [nh * nw, heads, hd, n]);
    let v = split(&v, [0, 2, 4, 1, 3, 5], [nh * nw, heads, n, hd]);
    let bias = g.weight(&format!("{name}.attn.relative_position_bias"), &[heads, n, n], &vals(b.attn.bias()));
    let biases: &[&str] = if shift > 0 { &[&bias, mask] } else { &[&bias] };
    let out = attention(g, &q, &kt, &v, biases, &format!("{name}.attn"));
    let out = g.reshape(&out, &[nh, nw, heads, win, win, hd]);
    let out = g.transpose(&out, &[0, 3, 1, 4, 2, 5]);
    let mut out = g.reshape(&out, &[hp, wp, c]);
    if shift > 0 {
        out = g.roll(&out, 0, shift as i64);
        out = g.roll(&out, 1, shift as i64);
    }
    if (hp, wp) != (h, w) {
        out = g.slice(&out, 0, 0, h);
        out = g.slice(&out, 1, 0, w);
    }
    let out = linear(g, &out, &format!("{name}.attn.proj"), &b.attn.proj);
    let x = g.add(x, &out);
    mlp_residual(g, &x, name, &b.norm2, [&b.fc1, &b.fc2], LN_EPS)
}

/// Patch merging on `x` `[h, w, C]` -> `[ceil(h/2), ceil(w/2), 2C]`.
fn patch_merging(g: &mut Graph, x: &V, name: &str, m: &PatchMerging) -> V {
    let [h, w, c] = [x.dims[0], x.dims[1], x.dims[2]];
    let x = g.pad_end(x, &[h % 2, w % 2, 0]);
    let (h2, w2) = (h.div_ceil(2), w.div_ceil(2));
    // [h2, dy, w2, dx, C] -> [h2, w2, dx, dy, C]: the order (0,0), (1,0), (0,1), (1,1).
    let t = g.reshape(&x, &[h2, 2, w2, 2, c]);
    let t = g.transpose(&t, &[0, 2, 3, 1, 4]);
    let t = g.reshape(&t, &[h2, w2, 4 * c]);
    let t = layer_norm(g, &t, &format!("{name}.norm"), &m.norm, LN_EPS);
    linear(g, &t, &format!("{name}.reduction"), &m.reduction)
}

fn swin(g: &mut Graph, img: &V, e: &SwinEncoder) -> Vec<V> {
    let x = normalise(g, img, [0.45; 3], [0.225; 3]);
    let x = g.pad_end(&x, &[0, x.dims[1] % 2, x.dims[2] % 2]);
    let x = conv(g, &x, "encoder.patch_embed.proj", &e.patch_embed, None);
    let x = g.transpose(&x, &[1, 2, 0]);
    let mut x = layer_norm(g, &x, "encoder.patch_embed.norm", &e.patch_norm, LN_EPS);
    let win = e.window_size;
    let mut outs = Vec::new();
    for (s, (stage, norm)) in e.stages.iter().zip(&e.out_norms).enumerate() {
        let (hp, wp) = (x.dims[0].div_ceil(win) * win, x.dims[1].div_ceil(win) * win);
        let nw = (hp / win) * (wp / win);
        let n = win * win;
        let mask =
            g.weight(&format!("encoder.layers.{s}.shift_mask"), &[nw, 1, n, n], &shift_mask(hp, wp, win, win / 2));
        for (j, block) in stage.blocks.iter().enumerate() {
            x = swin_block(g, &x, &format!("encoder.layers.{s}.blocks.{j}"), block, &mask);
        }
        let out = layer_norm(g, &x, &format!("encoder.norm{s}"), norm, LN_EPS);
        outs.push(g.transpose(&out, &[2, 0, 1]));
        if let Some(down) = &stage.downsample {
            x = patch_merging(g, &x, &format!("encoder.layers.{s}.downsample"), down);
        }
    }
    outs
}

// --- ResNet ---

fn res_block(g: &mut Graph, x: &V, name: &str, b: &ResBlock) -> V {
    let shortcut = match &b.downsample {
        Some((c, bn)) => conv(g, x, &format!("{name}.downsample"), c, Some(bn)),
        None => x.clone(),
    };
    let last = b.convs.len() - 1;
    let mut y = x.clone();
    for (i, (c, bn)) in b.convs.iter().zip(&b.bns).enumerate() {
        y = conv(g, &y, &format!("{name}.conv{}", i + 1), c, Some(bn));
        if i < last {
            y = g.unary("Relu", &y);
        }
    }
    let y = g.add(&y, &shortcut);
    g.unary("Relu", &y)
}

/// Monodepth2's `ResnetEncoder` on `img` (3 or 6 channels in [0, 1]) -> five features.
fn resnet(g: &mut Graph, img: &V, e: &ResnetEncoder, prefix: &str) -> Vec<V> {
    let x = normalise(g, img, [0.45; 3], [0.225; 3]);
    let x = conv(g, &x, &format!("{prefix}.conv1"), &e.conv1, Some(&e.bn1));
    let mut feats = vec![g.unary("Relu", &x)];
    let p = &e.maxpool;
    let pads = match p.padding {
        PaddingConfig2d::Explicit(t, l, b, r) => [t, l, b, r],
        _ => [0; 4],
    };
    let [kh, kw] = p.kernel_size;
    let out = |size: usize, i: usize| (size + pads[i] + pads[i + 2] - [kh, kw][i]) / p.stride[i] + 1;
    let f = &feats[0];
    let dims = vec![f.dims[0], out(f.dims[1], 0), out(f.dims[2], 1)];
    let mut x = g.op(
        "MaxPool",
        &[&f.name],
        vec![
            Attr::Ints("kernel_shape", vec![kh as i64, kw as i64]),
            Attr::Ints("strides", p.stride.iter().map(|&s| s as i64).collect()),
            Attr::Ints("pads", pads.iter().map(|&v| v as i64).collect()),
        ],
        dims,
        &format!("{prefix}.maxpool"),
    );
    for (l, layer) in e.layers.iter().enumerate() {
        for (i, block) in layer.iter().enumerate() {
            x = res_block(g, &x, &format!("{prefix}.layer{}.{i}", l + 1), block);
        }
        feats.push(x.clone());
    }
    feats
}

// --- ViT ---

fn vit_block(g: &mut Graph, x: &V, name: &str, b: &VitBlock) -> V {
    let [t, c] = [x.dims[0], x.dims[1]];
    let heads = b.num_heads;
    let d = c / heads;
    let y = layer_norm(g, x, &format!("{name}.norm1"), &b.norm1, VIT_LN_EPS);
    let [q, k, v] = qkv_projections(g, &y, &format!("{name}.attn"), &b.qkv, heads);
    // [T, C] -> [T, heads, d] -> heads first ([heads, T, d]; the key as [heads, d, T]).
    let mut split = |x: &V, perm: [usize; 3]| {
        let r = g.reshape(x, &[t, heads, d]);
        g.transpose(&r, &perm)
    };
    let (q, kt, v) = (split(&q, [1, 0, 2]), split(&k, [1, 2, 0]), split(&v, [1, 0, 2]));
    let out = attention(g, &q, &kt, &v, &[], &format!("{name}.attn"));
    let out = g.transpose(&out, &[1, 0, 2]);
    let out = g.reshape(&out, &[t, c]);
    let out = linear(g, &out, &format!("{name}.attn.proj"), &b.proj);
    let x = g.add(x, &out);
    mlp_residual(g, &x, name, &b.norm2, [&b.fc1, &b.fc2], VIT_LN_EPS)
}

fn vit(g: &mut Graph, img: &V, e: &VitEncoder) -> Vec<V> {
    let x = normalise(g, img, e.mean, e.std);
    let x = conv(g, &x, "encoder.patch_embed.proj", &e.patch_embed, None);
    let [c, gh, gw] = [x.dims[0], x.dims[1], x.dims[2]];
    let x = g.reshape(&x, &[c, gh * gw]);
    let x = g.transpose(&x, &[1, 0]);
    let mut prefix = param(&e.cls_token);
    if let Some(t) = &e.dist_token {
        prefix.extend(param(t));
    }
    let p = prefix.len() / c;
    let prefix = g.weight("encoder.prefix_tokens", &[1, p, c], &prefix);
    // The prefix tokens repeated over the batch: Expand to [batch, p, C].
    let batch = g.leading_shape(&x, 0);
    let pc = g.ints(&[p as i64, c as i64]);
    let shape = g.node("Concat", &[&batch, &pc], vec![Attr::Int("axis", 0)], "encoder.prefix_shape");
    let prefix = g.op("Expand", &[&prefix, &shape], vec![], vec![p, c], "encoder.prefix");
    let x = g.concat(&[prefix, x], 0, "encoder.tokens");
    let pos = g.weight("encoder.pos_embed", &[1, p + gh * gw, c], &param(&e.pos_embed));
    let mut x = g.binary("Add", &x, &pos);
    for (i, block) in e.blocks.iter().enumerate() {
        x = vit_block(g, &x, &format!("encoder.blocks.{i}"), block);
    }
    let x = layer_norm(g, &x, "encoder.norm", &e.norm, VIT_LN_EPS);
    let x = g.slice(&x, 0, p, p + gh * gw);
    let x = g.transpose(&x, &[1, 0]);
    vec![g.reshape(&x, &[c, gh, gw])]
}

// --- DCMNet ---

/// DCMNet's `fpn_bottleneck` (a 3x3 ConvModule, zero padding 1) of `parts` each resized
/// bilinearly to `height` x `width` and concatenated, without resizing its input channels:
/// per part, the width resized first (`Cin` channels at the part's own height), then one
/// 1x3 convolution gives the products of each kernel row `ky` (`[(C, ky), h_i, W]`), and
/// one matrix product `[H, Σ 3 h_i]` does the height resize, the row taps' shifts and the
/// sum over parts at once. Equal to `conv(cat(resize(parts)))` up to float rounding, in
/// about a third of its arithmetic at DCMNet's scale 0 (swindepth's own forward goes further,
/// [`crate::ops::resize_conv`], with kernels ONNX has no operator for).
fn resized_conv3x3(g: &mut Graph, parts: &[V], name: &str, m: &ConvModule, height: usize, width: usize) -> V {
    let [co, cin_all, kh, kw] = m.conv.weight.dims();
    assert_eq!((kh, kw), (3, 3), "{name}: a 3x3 bottleneck");
    let w = param(&m.conv.weight);
    let (scale, shift) = bn_affine(&m.bn);
    // The height product's matrix `[height, Σ 3 h_i]`, the parts' blocks side by side.
    let k: usize = parts.iter().map(|p| 3 * p.dims[1]).sum();
    let mut mat = vec![0.0f32; height * k];
    let mut column = 0;
    let mut stacked = Vec::new();
    let mut offset = 0;
    for (j, part) in parts.iter().enumerate() {
        let [cin, h, _] = [part.dims[0], part.dims[1], part.dims[2]];
        let x = g.resize(part, h, width);
        // [co, ci, ky, kx] -> [(co, ky), ci, 1, kx], the BatchNorm's scale folded in.
        let mut wj = vec![0.0f32; co * 3 * cin * 3];
        for o in 0..co {
            for ky in 0..3 {
                for ci in 0..cin {
                    for kx in 0..3 {
                        let v = w[((o * cin_all + offset + ci) * 3 + ky) * 3 + kx] as f64 * scale[o];
                        wj[(((o * 3 + ky) * cin + ci) * 3) + kx] = v as f32;
                    }
                }
            }
        }
        offset += cin;
        let y = g.conv(
            &x,
            &format!("{name}.part{j}"),
            (&wj, [co * 3, cin, 1, 3]),
            None,
            ConvGeometry { stride: [1, 1], pads: [0, 1, 0, 1], dilation: [1, 1], groups: 1 },
        );
        stacked.push(g.reshape(&y, &[co, 3 * h, width]));
        // Row y of the output takes, for kernel row ky, row y + ky - 1 of the part resized
        // to `height` (zero outside: the convolution's padding).
        let r = resize_matrix(h, height);
        for yo in 0..height {
            for ky in 0..3 {
                let Some(src) = (yo + ky).checked_sub(1).filter(|&s| s < height) else { continue };
                let at = yo * k + column + ky * h;
                mat[at..at + h].copy_from_slice(&r[src * h..(src + 1) * h]);
            }
        }
        column += 3 * h;
    }
    assert_eq!(offset, cin_all, "{name}: the parts' channels");
    let cat = g.concat(&stacked, 1, &format!("{name}.rows"));
    let mat = g.weight(&format!("{name}.row_resize"), &[height, k], &mat);
    let y = g.op("MatMul", &[&mat, &cat.name], vec![], vec![co, height, width], name);
    let shift: Vec<f32> = shift.iter().map(|&v| v as f32).collect();
    let shift = g.weight(&format!("{name}.shift"), &[co, 1, 1], &shift);
    let y = g.binary("Add", &y, &shift);
    g.unary("Relu", &y)
}

fn dcmnet(g: &mut Graph, feats: &[V], d: &DcmNet) -> Vec<V> {
    let levels = d.fpn_bottleneck.len();
    let mut lat: Vec<V> = d
        .laterals
        .iter()
        .zip(feats)
        .enumerate()
        .map(|(i, (l, f))| conv_module(g, f, &format!("decoder.lateral_convs.{i}"), l))
        .collect();
    let top = &feats[levels - 1];
    lat.push(match &d.top {
        Top::Lateral(m) => conv_module(g, top, &format!("decoder.lateral_convs.{}", levels - 1), m),
        Top::Ppm(ppm) => {
            let [c, h, w] = [top.dims[0], top.dims[1], top.dims[2]];
            let mut parts = vec![top.clone()];
            for (i, (m, &s)) in ppm.pools.iter().zip(&ppm.scales).enumerate() {
                let name = format!("decoder.psp_modules.{i}");
                // Adaptive average pooling as two products with the bins' averaging matrices.
                let pw = g.weight(&format!("{name}.pool_w"), &[w, s], &pool_matrix(w, s, true));
                let t = g.op("MatMul", &[&top.name, &pw], vec![], vec![c, h, s], &format!("{name}.pool_cols"));
                let ph = g.weight(&format!("{name}.pool_h"), &[s, h], &pool_matrix(h, s, false));
                let t = g.op("MatMul", &[&ph, &t.name], vec![], vec![c, s, s], &format!("{name}.pool"));
                let t = conv_module(g, &t, &name, m);
                parts.push(g.resize(&t, h, w));
            }
            let cat = g.concat(&parts, 0, "decoder.psp_cat");
            conv_module(g, &cat, "decoder.bottleneck", &ppm.bottleneck)
        }
    });
    if d.top_down {
        for i in (1..levels).rev() {
            let (h, w) = (lat[i - 1].dims[1], lat[i - 1].dims[2]);
            let up = g.resize(&lat[i], h, w);
            lat[i - 1] = g.add(&lat[i - 1], &up);
        }
    }
    let mut fpn: Vec<V> = d
        .fpn_convs
        .iter()
        .zip(&lat)
        .enumerate()
        .map(|(i, (c, l))| conv_module(g, l, &format!("decoder.fpn_convs.{i}"), c))
        .collect();
    fpn.push(lat[levels - 1].clone());
    let mut disps = vec![None; levels];
    for s in (0..levels).rev() {
        let (h, w) = (2 * fpn[s].dims[1], 2 * fpn[s].dims[2]);
        let used = if d.dense { &fpn[s..] } else { &fpn[s..s + 1] };
        let x = resized_conv3x3(g, used, &format!("decoder.fpn_bottleneck.{s}"), &d.fpn_bottleneck[s], h, w);
        let y = conv(g, &x, &format!("decoder.last_layer.{s}"), &d.last_layer[s], None);
        disps[s] = Some(g.unary("Sigmoid", &y));
    }
    disps.into_iter().map(|d| d.expect("every scale")).collect()
}

// --- U-Net ---

fn conv3x3(g: &mut Graph, x: &V, name: &str, c: &Conv3x3) -> V {
    let x = g.reflect_pad1(x);
    conv(g, &x, name, &c.conv, None)
}

fn unet(g: &mut Graph, feats: &[V], d: &UnetDecoder, size: [usize; 2]) -> Vec<V> {
    let levels = d.stages.len();
    let skips = feats.len() > 1;
    let mut x = feats[feats.len() - 1].clone();
    let mut disps = vec![None, None, None, None];
    for (stage, i) in d.stages.iter().zip((0..levels).rev()) {
        let y = conv3x3(g, &x, &format!("decoder.upconv_{i}_0"), &stage.upconv0);
        x = g.op("Elu", &[&y.name], vec![Attr::Float("alpha", 1.0)], y.dims.clone(), &format!("{}.elu", y.name));
        let target = [size[0] >> i, size[1] >> i];
        if x.dims[1] < target[0] || x.dims[2] < target[1] {
            x = g.resize_nearest(&x, target[0], target[1]);
        }
        if skips && i > 0 {
            x = g.concat(&[x, feats[i - 1].clone()], 0, &format!("decoder.skip_{i}"));
        }
        let y = conv3x3(g, &x, &format!("decoder.upconv_{i}_1"), &stage.upconv1);
        x = g.op("Elu", &[&y.name], vec![Attr::Float("alpha", 1.0)], y.dims.clone(), &format!("{}.elu", y.name));
        if i < 4 {
            let y = conv3x3(g, &x, &format!("decoder.dispconv_{i}"), &d.dispconvs[i]);
            disps[i] = Some(g.unary("Sigmoid", &y));
        }
    }
    disps.into_iter().map(|d| d.expect("every scale")).collect()
}

/// The depth network on `img` `[B, 3, H, W]` in [0, 1] -> sigmoid disparities at scales 0..3.
pub fn depth(g: &mut Graph, img: &V, net: &DepthNet) -> Vec<V> {
    let size = [img.dims[1], img.dims[2]];
    let feats = match &net.encoder {
        Encoder::Swin(e) => swin(g, img, e),
        Encoder::Resnet(e) => resnet(g, img, e, "encoder"),
        Encoder::Vit(e) => vit(g, img, e),
    };
    match &net.decoder {
        Decoder::Dcmnet(d) => dcmnet(g, &feats, d),
        Decoder::Unet(d) => unet(g, &feats, d, size),
    }
}

/// The pose network on two frames `[B, 3, H, W]` in temporal order -> `(axisangle,
/// translation)` `[B, 2, 3]` each (Monodepth2's `PoseDecoder` outputs, x0.01 and the
/// translation gain applied) and the transform of slot 0 `[B, 4, 4]`,
/// `transformation_from_parameters(axisangle[:, 0], translation[:, 0])` (what
/// `Predictor::relative_pose` returns).
pub fn pose(g: &mut Graph, first: &V, second: &V, net: &PoseNet) -> (V, V, V) {
    let pair = g.concat(&[first.clone(), second.clone()], 0, "pose.pair");
    let pair = if net.input_scale > 1 {
        let k = net.input_scale as i64;
        let d = &pair.dims;
        let dims = vec![d[0], d[1] / k as usize, d[2] / k as usize];
        g.op(
            "AveragePool",
            &[&pair.name],
            vec![Attr::Ints("kernel_shape", vec![k, k]), Attr::Ints("strides", vec![k, k])],
            dims,
            "pose.pooled",
        )
    } else {
        pair
    };
    let feats = resnet(g, &pair, &net.encoder, "pose_encoder");
    let last = feats.last().expect("five features");
    let dec = &net.decoder;
    let x = conv(g, last, "pose.squeeze", &dec.squeeze, None);
    let mut x = g.unary("Relu", &x);
    for (i, c) in dec.convs.iter().enumerate() {
        x = conv(g, &x, &format!("pose.pose_{i}"), c, None);
        if i + 1 < dec.convs.len() {
            x = g.unary("Relu", &x);
        }
    }
    let x = g.op(
        "ReduceMean",
        &[&x.name],
        vec![Attr::Ints("axes", vec![2, 3]), Attr::Int("keepdims", 0)],
        vec![x.dims[0]],
        "pose.mean",
    );
    let hundredth = g.scalar(0.01);
    let x = g.binary("Mul", &x, &hundredth);
    let x = g.reshape(&x, &[POSE_FRAMES, 6]);
    let axisangle = g.slice(&x, 1, 0, 3);
    let mut translation = g.slice(&x, 1, 3, 6);
    if net.translation_gain != 1.0 {
        let gain = g.scalar(net.translation_gain);
        translation = g.binary("Mul", &translation, &gain);
    }
    let transform = transform(g, &axisangle, &translation);
    (axisangle, translation, transform)
}

/// Monodepth2's `transformation_from_parameters(axisangle[:, 0], translation[:, 0])`
/// (`invert=False`): `[R t; 0 1]` with `R` from the axis-angle as `rot_from_axisangle`.
fn transform(g: &mut Graph, axisangle: &V, translation: &V) -> V {
    let v = g.slice(axisangle, 0, 0, 1);
    let v = g.reshape(&v, &[3]);
    let t = g.slice(translation, 0, 0, 1);
    let t = g.reshape(&t, &[3]);
    let sq = g.binary("Mul", &v, &v.name);
    let axis = g.ints(&[1]);
    let sum = g.op("ReduceSum", &[&sq.name, &axis], vec![Attr::Int("keepdims", 1)], vec![1], "pose.angle_sq");
    let min = g.scalar(1e-20);
    let sum = g.binary("Max", &sum, &min);
    let angle = g.unary("Sqrt", &sum);
    let eps = g.scalar(1e-7);
    let denom = g.binary("Add", &angle, &eps);
    let axis = g.binary("Div", &v, &denom.name);
    let ca = g.unary("Cos", &angle);
    let sa = g.unary("Sin", &angle);
    let one = g.scalar(1.0);
    let one_v = g.op("Sub", &[&one, &ca.name], vec![], vec![1], "pose.one_minus_cos");
    let col = |g: &mut Graph, x: &V, i: usize| g.slice(x, 0, i, i + 1);
    let (x, y, z) = (col(g, &axis, 0), col(g, &axis, 1), col(g, &axis, 2));
    let mul = |g: &mut Graph, a: &V, b: &V| g.binary("Mul", a, &b.name);
    let (xs, ys, zs) = (mul(g, &x, &sa), mul(g, &y, &sa), mul(g, &z, &sa));
    let (xc, yc, zc) = (mul(g, &x, &one_v), mul(g, &y, &one_v), mul(g, &z, &one_v));
    let (xyc, yzc, zxc) = (mul(g, &x, &yc), mul(g, &y, &zc), mul(g, &z, &xc));
    let add = |g: &mut Graph, a: &V, b: &V| g.binary("Add", a, &b.name);
    let sub = |g: &mut Graph, a: &V, b: &V| g.binary("Sub", a, &b.name);
    let r00 = {
        let p = mul(g, &x, &xc);
        add(g, &p, &ca)
    };
    let r01 = sub(g, &xyc, &zs);
    let r02 = add(g, &zxc, &ys);
    let r10 = add(g, &xyc, &zs);
    let r11 = {
        let p = mul(g, &y, &yc);
        add(g, &p, &ca)
    };
    let r12 = sub(g, &yzc, &xs);
    let r20 = sub(g, &zxc, &ys);
    let r21 = add(g, &yzc, &xs);
    let r22 = {
        let p = mul(g, &z, &zc);
        add(g, &p, &ca)
    };
    let (t0, t1, t2) = (col(g, &t, 0), col(g, &t, 1), col(g, &t, 2));
    let zero = g.binary("Sub", &ca, &ca.name);
    let onev = g.binary("Add", &zero, &one);
    let entries = [r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2, zero.clone(), zero.clone(), zero, onev];
    let m = g.concat(&entries, 0, "pose.transform_entries");
    g.reshape(&m, &[4, 4])
}
