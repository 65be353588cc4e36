"""PyTorch's and ONNX Runtime's side of docs/performance.md's side-by-side table: the official SwinDepth
code (../shared/reference/official, unmodified, with the reference's stubs) timed as `swindepth
bench` times ours. Run by scripts/side_by_side.sh, which interleaves it with our rows.

  python scripts/side_by_side.py forward --config paper --height 192 --width 640 --batch 1
  python scripts/side_by_side.py onnx    --config paper --height 192 --width 640 --batch 1
  python scripts/side_by_side.py step    --config demo  --height 64  --width 224 --batch 6 --world data/synth

forward: the official encoder + DCMNet in eval mode under no_grad (all four disparities).
onnx:    the same model exported with torch.onnx.export(dynamo=True) (the legacy exporter refuses
         the PPM's adaptive pooling), run by ONNX Runtime's CPU provider; the largest difference to
         PyTorch's disparities is printed.
step:    the official Trainer's step as its run_epoch times it (process_batch + zero_grad +
         backward + Adam), on one batch of the world drawn by its own loader; loading not timed.
Each prints one JSON line: what, median_s, seconds, peak_rss_mb (the process's maximum resident
memory). Threads: --threads (2, as ours); ORT gets intra_op_num_threads = threads.
"""
import argparse, json, os, resource, shutil, statistics, sys, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument('what', choices=['forward', 'onnx', 'step'])
ap.add_argument('--config', choices=['paper', 'demo'], default='paper')
ap.add_argument('--height', type=int, default=192)
ap.add_argument('--width', type=int, default=640)
ap.add_argument('--batch', type=int, default=1)
ap.add_argument('--world', default='data/synth', help='a KITTI-layout folder (step only)')
ap.add_argument('--threads', type=int, default=2)
ap.add_argument('--warmup', type=int, default=2)
ap.add_argument('--iterations', type=int, default=5)
ap.add_argument('--onnx-cache', default=None, help='where the exported model is kept between runs')
ap.add_argument('--reference', default=os.environ.get('SWINDEPTH_REFERENCE', os.path.join(
    os.path.dirname(os.path.abspath(__file__)), '..', '..', 'shared', 'reference')))
a = ap.parse_args()
ref = os.path.abspath(a.reference)
if not os.path.isdir(os.path.join(ref, 'official')):
    sys.exit(f'{ref}: no official/ here (set SWINDEPTH_REFERENCE to ../shared/reference)')
world = os.path.abspath(a.world)
CFG = {'paper': dict(embed=64, depths=(2, 2, 18, 2), heads=(4, 8, 16, 32), channels=128, drop_path=0.2),
       'demo': dict(embed=32, depths=(2, 2, 2, 2), heads=(1, 2, 4, 8), channels=32, drop_path=0.1)}[a.config]

# The official code reads its split from its own folder: a scratch copy, as run_official.py does.
scratch = tempfile.mkdtemp(prefix='side_by_side_')
code = os.path.join(scratch, 'official')
shutil.copytree(os.path.join(ref, 'official'), code)
os.makedirs(os.path.join(code, 'splits', 'world'))
for s in ('train', 'val'):
    src = os.path.join(world, 'splits', s + '_files.txt')
    if a.what == 'step' and not os.path.exists(src):
        sys.exit(f'{src}: missing (--world must be a swindepth synth world)')
    if os.path.exists(src):
        shutil.copy(src, os.path.join(code, 'splits', 'world'))
sys.path[:0] = [os.path.join(ref, 'stubs'), code]
os.chdir(code)

import PIL.Image
PIL.Image.ANTIALIAS = PIL.Image.LANCZOS
import torch
torch.set_num_threads(a.threads)
torch.Tensor.cuda = lambda self, *args, **kw: self
import networks, datasets


class Encoder(networks.H_Transformer):
    def __init__(self, **kw):
        super().__init__(window_size=4, embed_dim=CFG['embed'], depths=CFG['depths'], num_heads=CFG['heads'],
                         drop_path_rate=CFG['drop_path'])

    def load_state_dict(self, sd, strict=True):
        return None if sd is SCRATCH else super().load_state_dict(sd, strict)


class Decoder(networks.DCMNet):
    def __init__(self, **kw):
        e = CFG['embed']
        kw.update(in_channels=[e, 2 * e, 4 * e, 8 * e], channels=CFG['channels'])
        super().__init__(**kw)


SCRATCH = object()
networks.H_Transformer, networks.DCMNet = Encoder, Decoder
_load = torch.load
torch.load = lambda f, *args, **kw: ({'encoder': SCRATCH} if str(f).endswith('104checkpoint.pth') and not os.path.exists(f)
                                      else _load(f, *args, **kw))
datasets.KITTIRAWDataset.check_depth = lambda self: False


def timed(fn):
    for _ in range(a.warmup):
        fn()
    out = []
    for _ in range(a.iterations):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def report(what, seconds, **extra):
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(dict(what=what, config=a.config, height=a.height, width=a.width, batch=a.batch,
                          threads=a.threads, median_s=statistics.median(seconds), seconds=seconds,
                          peak_rss_mb=round(rss), torch=torch.__version__, **extra)))


class Depth(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = Encoder()
        self.decoder = Decoder(in_index=[0, 1, 2, 3], pool_scales=(1, 2, 3, 6), dropout_ratio=0.1, num_classes=1,
                               norm_cfg=dict(type='BN', requires_grad=True), align_corners=False)

    def forward(self, x):
        out = self.decoder(self.encoder(x))
        return tuple(out[('disp', s)] for s in range(4))


torch.manual_seed(0)
if a.what in ('forward', 'onnx'):
    model = Depth().eval()
    x = torch.rand(a.batch, 3, a.height, a.width)
    if a.what == 'forward':
        with torch.no_grad():
            report('pytorch depth forward', timed(lambda: model(x)))
    else:
        import numpy as np, onnxruntime as ort
        path = a.onnx_cache or os.path.join(scratch, 'depth.onnx')
        exported_here = not os.path.exists(path)
        if exported_here:
            with torch.no_grad():
                torch.onnx.export(model, (x,), path + '.tmp', dynamo=True, external_data=False)
            os.replace(path + '.tmp', path)
        o = ort.SessionOptions()
        o.intra_op_num_threads, o.inter_op_num_threads = a.threads, 1
        sess = ort.InferenceSession(path, o, providers=['CPUExecutionProvider'])
        name = sess.get_inputs()[0].name
        # A cached export carries another process's weights: compared only when exported here.
        got = sess.run(None, {name: x.numpy()})
        diff = None
        if exported_here:
            with torch.no_grad():
                want = model(x)
            diff = max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want))
        report('onnxruntime depth forward', timed(lambda: sess.run(None, {name: x.numpy()})),
               onnxruntime=ort.__version__, max_abs_diff_to_pytorch=diff)
else:
    sys.argv = ['train.py', '--data_path', world, '--log_dir', scratch, '--model_name', '.', '--split', 'world',
                '--png', '--no_cuda', '--weights_init', 'scratch', '--height', str(a.height), '--width', str(a.width),
                '--batch_size', str(a.batch), '--num_workers', '0', '--log_frequency', '100000']
    from options import MonodepthOptions
    from trainer import Trainer
    tr = Trainer(MonodepthOptions().parse())
    tr.set_train()
    inputs = next(iter(tr.train_loader))

    def step():
        outputs, losses = tr.process_batch(dict(inputs))
        tr.model_optimizer.zero_grad()
        losses['loss'].backward()
        tr.model_optimizer.step()

    report('official training step', timed(step))
shutil.rmtree(scratch, ignore_errors=True)
