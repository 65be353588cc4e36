"""The swindepth Python package against the command line and the official PyTorch outputs.

Run after `pip install .` (CI: `.ci/run`): `python -m pytest python/tests`. The command line
compared with is the `swindepth` binary the cargo build made (`SWINDEPTH_BIN`, else
`target/release/swindepth`), else the package's own console script.
"""

import json
import os
import shutil
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

import swindepth

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "tests" / "data" / "official_tiny"


def cli():
    """The command line to compare with, as an argv prefix."""
    explicit = os.environ.get("SWINDEPTH_BIN")
    if explicit:
        return [explicit]
    built = ROOT / "target" / "release" / "swindepth"
    if built.exists():
        return [str(built)]
    script = shutil.which("swindepth")
    assert script, "no swindepth binary: build it (cargo build --release) or pip install ."
    return [script]


def run_cli(*args):
    out = subprocess.run(cli() + [str(a) for a in args], capture_output=True, text=True)
    return out


def write_png(path, rgb):
    """A minimal RGB8 PNG writer (no imaging library needed): lossless, so the pixels the
    command line reads are exactly `rgb`."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    Path(path).write_bytes(png)


def test_image(h, w, seed):
    rng = np.random.default_rng(seed)
    # Smooth gradients plus noise: the network's input is a resized, textured picture.
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([x * 255 / max(w - 1, 1), y * 255 / max(h - 1, 1), (x + y) % 256], axis=-1)
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


test_image.__test__ = False  # a helper, not a test


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """The official parity fixture (tests/data/official_tiny) imported through the package."""
    out = tmp_path_factory.mktemp("tiny") / "tiny.safetensors"
    summary = swindepth.import_checkpoint(
        out, format="official", encoder=TINY / "encoder.pth", depth=TINY / "depth.pth"
    )
    assert Path(summary["out"]) == out and out.exists()
    assert summary["config"]["height"] == 64 and summary["config"]["width"] == 96
    assert summary["depth_params"] > 0 and summary["pose_params"] is None and summary["parts"] is None
    return out


@pytest.fixture(scope="session")
def model(tiny):
    return swindepth.load(tiny)


def test_load_gives_the_checkpoints_configuration(model, tiny):
    config = model.config
    assert isinstance(config, dict)
    assert (config["height"], config["width"]) == (64, 96) == model.input_size
    assert config["encoder"]["swin"]["embed_dim"] == 8
    assert not model.has_pose
    assert str(tiny) in repr(model)


def test_disparity_is_bit_for_bit_the_cli_save_npy(model, tiny, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    pictures = {"wide": test_image(50, 150, 0), "tall": test_image(120, 70, 1)}
    for stem, rgb in pictures.items():
        write_png(images / f"{stem}.png", rgb)
    res = tmp_path / "res"
    out = run_cli("predict", "--weights", tiny, "--input", images, "--out", res, "--save-npy")
    assert out.returncode == 0, out.stderr
    for stem, rgb in pictures.items():
        want = np.load(res / f"{stem}_disp.npy")
        got = model.disparity(rgb)
        assert got.dtype == np.float32 and got.shape == rgb.shape[:2] == want.shape
        assert np.array_equal(got, want), f"{stem}: max difference {np.abs(got - want).max()}"
        # Any memory layout gives the same values (a flipped view is not contiguous).
        flipped = rgb[:, ::-1]
        assert np.array_equal(model.disparity(flipped), model.disparity(np.ascontiguousarray(flipped)))


def test_forward_matches_the_official_pytorch_outputs(model):
    x = np.load(TINY / "input.npy")
    outs = model.forward(x)
    assert len(outs) == 4
    for s, got in enumerate(outs):
        want = np.load(TINY / f"disp_{s}.npy")
        assert got.shape == want.shape and got.dtype == np.float32
        diff = np.abs(got - want).max()
        assert diff <= 1e-4, f"scale {s}: {diff} from PyTorch"


def test_a_batch_of_three_equals_three_single_calls(model):
    images = [test_image(50, 150, 2), test_image(64, 96, 3), test_image(33, 41, 4)]
    batch = model.disparity(images)
    assert isinstance(batch, list) and len(batch) == 3
    for img, got in zip(images, batch):
        single = model.disparity(img)
        assert got.shape == single.shape == img.shape[:2]
        assert np.abs(got - single).max() <= 1e-6
    # A tuple is a batch too; a batch of one is the single call.
    assert np.array_equal(model.disparity((images[0],))[0], model.disparity(images[0]))


def test_depth_is_disp_to_depth_of_the_disparity(model):
    img = test_image(40, 60, 5)
    disp = model.disparity(img).astype(np.float64)
    depth = model.depth(img)
    want = 1.0 / (1.0 / 100.0 + (1.0 / 0.1 - 1.0 / 100.0) * disp)
    assert depth.shape == img.shape[:2] and depth.dtype == np.float32
    assert np.allclose(depth, want, rtol=1e-5, atol=0)
    assert depth.min() >= 0.1 - 1e-6 and depth.max() <= 100.0 + 1e-3
    assert [d.shape for d in model.depth([img, img])] == [img.shape[:2]] * 2


def test_pose_of_a_checkpoint_with_a_pose_network(tmp_path):
    # The smallest trained run: one step of the demo preset on a small synthetic world.
    world, run = tmp_path / "world", tmp_path / "run"
    assert swindepth.main(["synth", "--out", world, "--drives", "3", "--frames", "4", "--no-lidar"]) == 0
    args = ["train", "--data-path", world, "--split-file", world / "splits" / "train_files.txt", "--out", run,
            "--preset", "demo", "--steps", "1", "--batch-size", "1"]
    assert swindepth.main(args) == 0
    model = swindepth.load(run / "weights.safetensors")
    assert model.has_pose
    a, b = test_image(96, 320, 6), test_image(96, 320, 7)
    m = model.pose(a, b)
    assert m.shape == (4, 4) and m.dtype == np.float64
    assert np.allclose(m[3], [0, 0, 0, 1])
    r = m[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-5), "a rotation"
    assert np.array_equal(m, model.pose(a, b)), "deterministic in eval mode"


def test_info_is_the_cli_json():
    got = swindepth.info("swindepth")
    assert got["depth_total"] == 25_150_396
    out = run_cli("info", "--model", "swindepth", "--json")
    assert out.returncode == 0, out.stderr
    assert got == json.loads(out.stdout)
    assert swindepth.info("monodepth2-r18")["model"] == "monodepth2-r18"


def test_evaluate_is_the_cli_eval(tmp_path):
    rng = np.random.default_rng(8)
    gt = rng.uniform(2, 70, (3, 40, 120)).astype(np.float32)
    gt[:, :5] = 0  # no ground truth there
    np.savez(tmp_path / "gt.npz", data=gt)
    disps = (1.0 / (gt + rng.uniform(-1, 1, gt.shape) + 5)).astype(np.float32)[:, ::2, ::2]
    disps = np.ascontiguousarray(disps)
    np.save(tmp_path / "disps.npy", disps)
    out = run_cli("eval", "--split", "eigen-benchmark", "--gt", tmp_path / "gt.npz",
                  "--disps", tmp_path / "disps.npy", "--json", tmp_path / "m.json")
    assert out.returncode == 0, out.stderr
    want = json.loads((tmp_path / "m.json").read_text())
    for given in [tmp_path / "disps.npy", str(tmp_path / "disps.npy"), disps, list(disps)]:
        report = swindepth.evaluate(tmp_path / "gt.npz", given, split="eigen-benchmark")
        assert report["metrics"] == want and report["images"] == 3
    folder = tmp_path / "maps"
    folder.mkdir()
    for i, d in enumerate(disps):
        np.save(folder / f"{i:04d}_disp.npy", d)
    assert swindepth.evaluate(tmp_path / "gt.npz", folder, split="eigen-benchmark")["metrics"] == want
    # predict's sigmoid disparities are mapped through disp_to_depth's range first.
    sigmoid = ((disps - 0.01) / (10 - 0.01)).astype(np.float32)
    scaled = swindepth.evaluate(tmp_path / "gt.npz", sigmoid, split="eigen-benchmark", kind="sigmoid")
    for k, v in want.items():
        assert scaled["metrics"][k] == pytest.approx(v, rel=1e-4)
    unscaled = swindepth.evaluate(tmp_path / "gt.npz", disps, split="eigen-benchmark", median_scaling=False)
    assert unscaled["metrics"]["abs_rel"] != want["abs_rel"]


def test_main_is_the_command_line(tmp_path, capfd):
    assert swindepth.main(["--version"]) == 0
    assert swindepth.__version__ in capfd.readouterr().out
    assert swindepth.main(["info", "--model", "no-such-model"]) == 2, "a usage error"
    assert "no-such-model" in capfd.readouterr().err
    code = swindepth.main(["predict", "--weights", tmp_path / "missing.safetensors", "--input", tmp_path])
    assert code == 1
    assert "missing.safetensors" in capfd.readouterr().err
    # The console script pip installs beside the interpreter.
    script = Path(sys.executable).parent / "swindepth"
    if script.exists():
        out = subprocess.run([str(script), "--help"], capture_output=True, text=True)
        assert out.returncode == 0 and "Usage: swindepth" in out.stdout, out.stderr
        out = subprocess.run([str(script), "info", "--json"], capture_output=True, text=True)
        assert out.returncode == 0 and json.loads(out.stdout)["depth_total"] == 25_150_396


def test_the_readme_example_runs(tiny, tmp_path, monkeypatch, capsys):
    pytest.importorskip("PIL", reason="the README's example opens its image with Pillow")
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("\n## Python\n"):]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) == 5
    # The files it names: a checkpoint at runs/demo/ and an image.
    (tmp_path / "runs" / "demo").mkdir(parents=True)
    shutil.copy(tiny, tmp_path / "runs" / "demo" / "weights.safetensors")
    write_png(tmp_path / "frame.png", test_image(90, 160, 10))
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.startswith("median depth ")


def test_errors_are_python_exceptions_with_the_cli_messages(model, tmp_path):
    missing = tmp_path / "missing.safetensors"
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        swindepth.load(missing)
    with pytest.raises(ValueError, match="encoder.pth"):
        swindepth.load(TINY / "encoder.pth")  # a PyTorch file, not one of our checkpoints
    with pytest.raises(ValueError, match="unknown device"):
        swindepth.load(TINY / "encoder.pth", device="tpu")
    with pytest.raises(ValueError, match="applies to --device wgpu or vulkan"):
        swindepth.load(TINY / "encoder.pth", adapter="cpu")
    if not os.environ.get("SWINDEPTH_PYTHON_GPU"):
        with pytest.raises(ValueError, match="--features gpu"):
            swindepth.load(TINY / "encoder.pth", device="wgpu")
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        model.disparity(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(10, 10, 4\)"):
        model.disparity(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(ValueError, match="image 1"):
        model.disparity([np.zeros((10, 10, 3), np.uint8), "not an image"])
    with pytest.raises(ValueError, match="empty list"):
        model.disparity([])
    with pytest.raises(ValueError, match="no pose network"):
        model.pose(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match=r"\[B, 3, 64, 96\]"):
        model.forward(np.zeros((1, 3, 32, 32), np.float32))
    with pytest.raises(ValueError, match="unknown architecture"):
        swindepth.info("resnet-9000")
    with pytest.raises(ValueError, match="unknown checkpoint format"):
        swindepth.import_checkpoint(tmp_path / "x.safetensors", format="caffe", encoder=TINY / "encoder.pth")
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        swindepth.import_checkpoint(tmp_path / "x.safetensors", encoder=tmp_path / "nope.pth", depth=TINY / "depth.pth")
    with pytest.raises(ValueError, match="depth_f16_missing.pth"):
        swindepth.import_checkpoint(tmp_path / "x.safetensors", encoder=TINY / "encoder.pth",
                                    depth=TINY / "depth_f16_missing.pth")
    assert not (tmp_path / "x.safetensors").exists(), "nothing written on an error"
    with pytest.raises(FileNotFoundError, match="gt.npz"):
        swindepth.evaluate(tmp_path / "gt.npz", np.zeros((1, 4, 4), np.float32))
    # The interpreter is still alive and the model still works.
    assert model.disparity(np.zeros((10, 10, 3), np.uint8)).shape == (10, 10)


def test_the_gil_is_released_during_computation(model):
    # A big image: the resizes take long enough to see whether another thread runs meanwhile.
    img = test_image(3000, 4000, 9)
    start = time.perf_counter()
    model.disparity(img)
    alone = time.perf_counter() - start
    gaps, done = [], threading.Event()

    def worker():
        model.disparity(img)
        done.set()

    t = threading.Thread(target=worker)
    last = time.perf_counter()
    t.start()
    while not done.is_set():
        time.sleep(0.001)
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
    t.join()
    # With the GIL held, this loop would stall for the whole call.
    assert len(gaps) > 5 and max(gaps) < alone / 2, f"call {alone:.3f} s, longest stall {max(gaps):.3f} s"


def test_images_too_large_for_the_machine_are_value_errors_before_any_copy(model):
    # A strided view of three bytes that claims 30 GB: refused on its shape, never copied.
    huge = np.lib.stride_tricks.as_strided(np.zeros(3, np.uint8), shape=(100000, 100000, 3), strides=(0, 0, 1))
    with pytest.raises(ValueError, match=r"\(100000, 100000, 3\)"):
        model.disparity(huge)
    # A list whose copies cannot fit this machine: one check before any copy.
    big = np.broadcast_to(np.zeros((1, 1, 3), np.uint8), (16000, 16000, 3))
    with pytest.raises(ValueError, match="pass fewer at a time"):
        model.disparity([big] * 1000)
    # A list longer than a batch runs in batches and equals single calls.
    img = test_image(24, 40, 7)
    maps = model.disparity([img] * 20)
    assert len(maps) == 20 and np.array_equal(maps[19], model.disparity(img))


def test_a_panic_is_a_runtime_error_and_main_returns_codes(capfd):
    with pytest.raises(RuntimeError, match="internal error.*boundary check"):
        swindepth._swindepth._panic_for_tests("boundary check")
    # The probe's panic (bench --forward-batch 0) is an exit code now, not an exception.
    assert swindepth.main(["bench", "--model", "demo", "--forward-batch", "0"]) == 1
    assert "at least 1" in capfd.readouterr().err


def test_evaluate_takes_float64_like_the_cli_and_refuses_empty_maps(tmp_path):
    gt = ROOT / "tests" / "data" / "monodepth2_eval" / "gt_eigen.npz"
    disps = np.load(ROOT / "tests" / "data" / "monodepth2_eval" / "disps.npy")
    a = swindepth.evaluate(gt, disps.astype(np.float32))
    b = swindepth.evaluate(gt, disps.astype(np.float64))
    assert a["metrics"] == b["metrics"]
    with pytest.raises(ValueError, match="empty"):
        swindepth.evaluate(gt, [np.zeros((0, 5), np.float32)] * len(disps))


def _tree(folder):
    """Every file under `folder` with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def test_predict_writes_the_cli_files_byte_for_byte(tiny, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    for i, (h, w) in enumerate([(40, 64), (33, 50), (64, 96)]):
        write_png(images / f"frame{i}.png", test_image(h, w, 20 + i))
    cam = "60 0 30\n0 60 20\n0 0 1\n"
    (images / "cam.txt").write_text(cam)
    cli_out, py_out = tmp_path / "cli", tmp_path / "py"
    out = run_cli("predict", "--weights", tiny, "--input", images, "--out", cli_out, "--save-npy", "--ply", "--batch", "2")
    assert out.returncode == 0, out.stderr
    report = swindepth.predict(tiny, images, py_out, save_npy=True, ply=True, batch=2)
    assert report["written"] == 3 and report["failed"] == [] and report["video"] is None
    assert _tree(cli_out) == _tree(py_out) and len(_tree(py_out)) == 9
    # A loaded model predicts the same files.
    again = tmp_path / "again"
    swindepth.load(tiny).predict_files(images, again, save_npy=True, ply=True, batch=2)
    assert _tree(again) == _tree(py_out)
    # A video (made with ffmpeg where it is installed, as CI has it).
    if shutil.which("ffmpeg") is None:
        pytest.skip("no ffmpeg to make the test video")
    video = tmp_path / "clip.mp4"
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-f", "lavfi", "-i", "testsrc=size=96x64:rate=10", "-t", "1",
                    "-c:v", "libx264", "-pix_fmt", "yuv420p", str(video)], check=True)
    cli_v, py_v = tmp_path / "cli_v", tmp_path / "py_v"
    out = run_cli("predict", "--weights", tiny, "--input", video, "--out", cli_v)
    assert out.returncode == 0, out.stderr
    report = swindepth.predict(tiny, video, py_v)
    assert report["written"] == 10 and report["video"].endswith("clip_depth.mp4")
    assert _tree(cli_v) == _tree(py_v) and "clip_depth.mp4" in _tree(py_v)


def test_post_processing_is_the_clis(tiny, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    rgb = test_image(48, 80, 7)
    write_png(images / "a.png", rgb)
    res = tmp_path / "res"
    out = run_cli("predict", "--weights", tiny, "--input", images, "--out", res, "--save-npy", "--post-process")
    assert out.returncode == 0, out.stderr
    got = swindepth.load(tiny, post_process=True).disparity(rgb)
    assert np.array_equal(got, np.load(res / "a_disp.npy"))
    assert not np.array_equal(got, swindepth.load(tiny).disparity(rgb))
    py = tmp_path / "py"
    swindepth.predict(tiny, images, py, save_npy=True, post_process=True)
    assert _tree(py) == _tree(res)
