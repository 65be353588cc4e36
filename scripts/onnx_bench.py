"""Times an ONNX depth model in ONNX Runtime's CPU provider exactly as scripts/side_by_side.py
times the official model's export (the same session options, warm-up and iterations), for
docs/performance.md's ONNX rows. No PyTorch needed: numpy and onnxruntime.

  python scripts/onnx_bench.py model.onnx [--batch 1] [--threads 2]

Prints one JSON line: what, file, median_s, seconds, peak_rss_mb, onnxruntime.
"""
import argparse, json, resource, statistics, time

import numpy as np
import onnxruntime as ort

ap = argparse.ArgumentParser()
ap.add_argument('model')
ap.add_argument('--batch', type=int, default=1)
ap.add_argument('--threads', type=int, default=2)
ap.add_argument('--warmup', type=int, default=2)
ap.add_argument('--iterations', type=int, default=5)
a = ap.parse_args()

o = ort.SessionOptions()
o.intra_op_num_threads, o.inter_op_num_threads = a.threads, 1
t0 = time.perf_counter()
sess = ort.InferenceSession(a.model, o, providers=['CPUExecutionProvider'])
load_s = time.perf_counter() - t0
inp = sess.get_inputs()[0]
shape = [a.batch if not isinstance(d, int) else d for d in inp.shape]
x = np.random.default_rng(0).random(shape, dtype=np.float32)
for _ in range(a.warmup):
    sess.run(None, {inp.name: x})
seconds = []
for _ in range(a.iterations):
    t = time.perf_counter()
    sess.run(None, {inp.name: x})
    seconds.append(time.perf_counter() - t)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(dict(what='onnxruntime depth forward', file=a.model, batch=a.batch, threads=a.threads,
                      median_s=statistics.median(seconds), seconds=seconds, session_load_s=load_s,
                      peak_rss_mb=round(rss), onnxruntime=ort.__version__)))
