"""Writes tests/data/pretrained/: ImageNet-style checkpoints in the exact layouts of the real
libraries (torch.save / safetensors of torchvision's ResNets, timm's ViT-B/16, DeiT-B and the
distilled DeiT-B, the official SwinDepth ImageNet encoder), at full size with low-entropy
(periodic) weights so that zstd shrinks them to kilobytes, and the features those libraries
compute from them on a fixed image. Run: ~/ref-venv/bin/python scripts/make_pretrained_fixtures.py ../shared/reference/official
(torch 2.15, torchvision 0.29.2, timm 1.0.31, zstandard)."""
import io, math, sys, os
import numpy as np
import torch, torchvision, timm, zstandard
from safetensors.torch import save as st_save

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "pretrained")
sys.path.insert(0, sys.argv[1])  # the official code (networks/)
sys.path.insert(0, os.path.join(sys.argv[1], "..", "stubs"))  # its mmcv ConvModule stand-in
import networks  # noqa: E402
from networks.resnet_encoder import ResNetMultiImageInput  # noqa: E402

rng = np.random.default_rng(7)
PATTERN = torch.tensor(rng.uniform(-1, 1, 97), dtype=torch.float32)


def periodic(n, t):
    idx = (torch.arange(n) + 7 * t) % 97
    return PATTERN[idx]


def fill(sd):
    """Deterministic, periodic values of a sensible scale for every float tensor."""
    out = {}
    for t, (k, v) in enumerate(sd.items()):
        if not v.is_floating_point():
            out[k] = v.clone()
            continue
        p = periodic(v.numel(), t).reshape(v.shape)
        name = k.split(".")[-1]
        if name == "running_var":
            x = 1.0 + 0.5 * p.abs()
        elif name == "running_mean":
            x = 0.1 * p
        elif k.endswith("bn3.weight"):  # a bottleneck's last BN: small residual branches, so
            x = 0.2 + 0.02 * p            # that 23 blocks stay well conditioned in float32
        elif v.dim() == 1 and name == "weight":  # BN / LayerNorm scale
            x = 1.0 + 0.1 * p
        elif name == "bias" or v.dim() == 1:
            x = 0.05 * p
        elif v.dim() >= 2 and ("weight" in name):
            fan_in = v[0].numel()
            x = p * math.sqrt(3.0 / fan_in)
        else:  # pos_embed, cls/dist tokens, relative position tables
            x = 0.05 * p
        out[k] = x.to(v.dtype).contiguous()
    return out


def write(name, data):
    path = os.path.join(OUT, name + ".zst")
    with open(path, "wb") as f:
        f.write(zstandard.ZstdCompressor(level=19).compress(data))
    print(f"{path}: {len(data)} -> {os.path.getsize(path)} bytes")


def torch_bytes(obj):
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def image(h, w, phase):
    """0.5 + 0.5 sin(0.3 x + 0.7 y + 1.3 c + phase): the same formula in the Rust test."""
    c, y, x = torch.meshgrid(torch.arange(3.0), torch.arange(float(h)), torch.arange(float(w)), indexing="ij")
    return (0.5 + 0.5 * torch.sin(0.3 * x + 0.7 * y + 1.3 * c + phase)).unsqueeze(0)


SAMPLES = 1024


def save_npy(name, arrays):
    """Each array as every k-th element of its flattened values (k = ceil(n / 1024)), beside
    its shape: enough to catch a transposed or misplaced tensor, small enough to commit."""
    out = {}
    for k, v in arrays.items():
        flat = v.detach().reshape(-1).numpy().astype(np.float32)
        step = -(-flat.size // SAMPLES)
        out[k] = flat[::step]
        out[k + "__shape"] = np.array(v.shape, dtype=np.float64)
    np.savez(os.path.join(OUT, name), **out)


torch.set_grad_enabled(False)
feats = {}

# torchvision ResNets, features as Monodepth2's ResnetEncoder takes them.
def monodepth2_features(net, x):
    x = (x - 0.45) / 0.225
    f = [net.relu(net.bn1(net.conv1(x)))]
    y = net.maxpool(f[0])
    for layer in (net.layer1, net.layer2, net.layer3, net.layer4):
        y = layer(y)
        f.append(y)
    return f

img = image(64, 96, 0.0)
for name, ctor, kw in [("resnet18", torchvision.models.resnet18, {}),
                       ("resnet101", torchvision.models.resnet101, {})]:
    net = ctor(**kw).eval()
    sd = fill(net.state_dict())
    write(f"{name}.pth", torch_bytes(sd))
    if name == "resnet101":
        net = ctor(replace_stride_with_dilation=[False, True, True]).eval()
    net.load_state_dict(sd)
    for i, f in enumerate(monodepth2_features(net, img)):
        feats[f"{name}_{i}"] = f
    if name == "resnet18":
        # The pose encoder: Monodepth2's resnet_multiimage_input(18, pretrained=True, 2).
        pose = ResNetMultiImageInput(torchvision.models.resnet.BasicBlock, [2, 2, 2, 2], num_input_images=2).eval()
        loaded = dict(sd)
        loaded["conv1.weight"] = torch.cat([loaded["conv1.weight"]] * 2, 1) / 2
        pose.load_state_dict(loaded)
        pair = torch.cat([img, image(64, 96, 2.0)], 1)
        for i, f in enumerate(monodepth2_features(pose, pair)):
            feats[f"pose_{i}"] = f

# timm ViT-B/16 (safetensors, as the hub), DeiT-B (torch archive with its `model` entry) and
# the distilled DeiT-B (class and distillation tokens, a second head; safetensors), evaluated at a 32x64 input: timm resamples the 14x14 position embedding to the 2x4 grid.
vimg = image(32, 64, 1.0)
for name, arch, fmt in [("vit_b16", "vit_base_patch16_224.augreg_in21k", "safetensors"),
                        ("deit_b", "deit_base_patch16_224", "pth"),
                       ("deit_b_distilled", "deit_base_distilled_patch16_224", "safetensors")]:
    net = timm.create_model(arch, pretrained=False).eval()
    sd = fill(net.state_dict())
    if fmt == "safetensors":
        write(f"{name}.safetensors", st_save(sd))
    else:
        write(f"{name}.pth", torch_bytes({"model": sd}))
    small = timm.create_model(arch, pretrained=False, img_size=(32, 64)).eval()
    small.load_state_dict(timm.models.vision_transformer.checkpoint_filter_fn(sd, small))
    mean = torch.tensor(small.pretrained_cfg["mean"]).view(1, 3, 1, 1)
    std = torch.tensor(small.pretrained_cfg["std"]).view(1, 3, 1, 1)
    tokens = small.forward_features((vimg - mean) / std)  # [1, prefix + 6, 768], after the final norm
    grid = tokens[:, small.num_prefix_tokens:].reshape(1, 2, 4, -1).permute(0, 3, 1, 2)
    feats[f"{name}_features"] = grid
    # The 640x192 grid (12x40) of the position embedding, as timm resamples it.
    big = timm.layers.resample_abs_pos_embed(sd["pos_embed"], new_size=[12, 40], num_prefix_tokens=small.num_prefix_tokens)
    feats[f"{name}_pos_embed_12x40"] = big[0]

# The official ImageNet encoder checkpoint: {'encoder': H_Transformer state dict, ...}.
enc = networks.H_Transformer(window_size=4, embed_dim=64, depths=(2, 2, 18, 2), num_heads=(4, 8, 16, 32)).eval()
sd = fill(enc.state_dict())
write("imagenet_encoder.pth", torch_bytes({"encoder": sd, "epoch": 104, "best_acc1": torch.tensor(0.0)}))
enc.load_state_dict(sd)
for i, f in enumerate(enc(img)):  # the depth variant: (x - 0.45) / 0.225 inside
    feats[f"swin_{i}"] = f

save_npy("expected.npz", feats)
print({k: tuple(v.shape) for k, v in feats.items()})
