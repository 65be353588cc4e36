// Runs an exported depth model in onnxruntime-web's WebAssembly backend (under Node) on a
// float32 input and compares every output with the expected values (docs/onnx.md).
//
//   npm install onnxruntime-web                 # in any folder; run node from there
//   node scripts/onnx_web_check.mjs model.onnx input.bin H W expected_dir
//
// input.bin: [1, 3, H, W] float32 little-endian; expected_dir/<output>.bin likewise for each
// output (scripts write them from ONNX Runtime or swindepth). Prints one JSON line: the
// runtime's version and the largest absolute difference per output.
import { readFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import path from 'node:path';

const require = createRequire(path.join(process.cwd(), 'index.js'));
const ort = require('onnxruntime-web');
const [model, input, h, w, expected] = process.argv.slice(2);
const floats = (file) => {
  const b = readFileSync(file);
  return new Float32Array(b.buffer, b.byteOffset, b.length / 4);
};
ort.env.wasm.numThreads = 1;
const session = await ort.InferenceSession.create(readFileSync(model), { executionProviders: ['wasm'] });
const x = new ort.Tensor('float32', floats(input), [1, 3, Number(h), Number(w)]);
const t0 = performance.now();
const out = await session.run({ [session.inputNames[0]]: x });
const ms = performance.now() - t0;
const diffs = {};
for (const name of session.outputNames) {
  const want = floats(path.join(expected, `${name}.bin`));
  const got = out[name].data;
  let d = 0;
  for (let i = 0; i < want.length; i++) d = Math.max(d, Math.abs(got[i] - want[i]));
  diffs[name] = got.length === want.length ? d : `length ${got.length} against ${want.length}`;
}
console.log(JSON.stringify({ onnxruntime_web: ort.env.versions?.web ?? 'unknown', first_run_ms: Math.round(ms), max_abs_diff: diffs }));
