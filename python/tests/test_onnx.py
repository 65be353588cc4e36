"""`swindepth.export_onnx` and `swindepth export`: the exported model run by ONNX Runtime
against the official PyTorch outputs and the package's own forward, `onnx.checker`, the
README's ONNX Runtime example as written. Needs `onnx` and `onnxruntime` (CI's virtual
environment has them); skipped with the reason otherwise."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import swindepth

from test_swindepth import ROOT, TINY, cli, test_image, write_png

onnx = pytest.importorskip("onnx", reason="pip install onnx")
ort = pytest.importorskip("onnxruntime", reason="pip install onnxruntime")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "tiny.safetensors"
    swindepth.import_checkpoint(out, format="official", encoder=TINY / "encoder.pth", depth=TINY / "depth.pth")
    return out


@pytest.fixture(scope="module")
def exported(tiny):
    out = tiny.parent / "tiny.onnx"
    summary = swindepth.export_onnx(out, weights=tiny)
    assert Path(summary["depth"]) == out and summary["depth_bytes"] == out.stat().st_size
    assert summary["opset"] == 17 and summary["pose"] is None
    return out


def session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_onnx_runtime_matches_the_official_pytorch_outputs_and_the_package(exported, tiny):
    model = onnx.load(str(exported))
    onnx.checker.check_model(model, full_check=True)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["input_size"].startswith("64x96") and "disp_to_depth" in meta["depth_from_disparity"]
    s = session(exported)
    assert [i.name for i in s.get_inputs()] == ["image"]
    assert [o.name for o in s.get_outputs()] == ["disp_0", "disp_1", "disp_2", "disp_3", "depth"]
    x = np.load(TINY / "input.npy")
    got = s.run(None, {"image": x})
    ours = swindepth.load(tiny).forward(x)
    for scale in range(4):
        want = np.load(TINY / f"disp_{scale}.npy")
        assert got[scale].shape == want.shape
        assert np.abs(got[scale] - want).max() <= 1e-4, f"scale {scale} against PyTorch"
        assert np.abs(got[scale] - ours[scale]).max() <= 1e-4, f"scale {scale} against swindepth"
    # depth is disp_to_depth of disp_0 with the checkpoint's range (0.1, 100).
    want_depth = 1 / (0.01 + (10 - 0.01) * got[0])
    assert np.allclose(got[4], want_depth, rtol=1e-5)


def test_the_batch_is_dynamic(exported):
    s = session(exported)
    x = np.random.default_rng(0).random((3, 3, 64, 96), dtype=np.float32)
    batch = s.run(["disp_0"], {"image": x})[0]
    for i in range(3):
        single = s.run(["disp_0"], {"image": x[i : i + 1]})[0]
        assert np.abs(batch[i] - single[0]).max() <= 1e-5


def test_the_python_function_is_the_command_line(exported, tiny, tmp_path):
    out = tmp_path / "cli.onnx"
    r = subprocess.run(cli() + ["export", "--weights", str(tiny), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == exported.read_bytes()
    # An existing file is refused without --overwrite (the Python function alike).
    r = subprocess.run(cli() + ["export", "--weights", str(tiny), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1 and "exists" in r.stderr and str(out) in r.stderr
    with pytest.raises(ValueError, match="exists"):
        swindepth.export_onnx(out, weights=tiny)
    with pytest.raises(ValueError, match="unknown architecture"):
        swindepth.export_onnx(tmp_path / "x.onnx", model="swindepth-xl")
    with pytest.raises(ValueError, match="no pose network"):
        swindepth.export_onnx(tmp_path / "p.onnx", weights=tiny, pose=True)
    assert not (tmp_path / "p.onnx").exists() and not (tmp_path / "p_pose.onnx").exists()
    with pytest.raises(FileNotFoundError):
        swindepth.export_onnx(tmp_path / "y.onnx", weights=tmp_path / "missing.safetensors")
    one = swindepth.export_onnx(tmp_path / "one.onnx", weights=tiny, scales="0")
    assert [o.name for o in session(one["depth"]).get_outputs()] == ["disp_0", "depth"]


def test_the_readme_onnx_example_runs(exported, tmp_path, monkeypatch, capsys):
    pytest.importorskip("PIL", reason="the README's example opens its image with Pillow")
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("\n## Deploy: ONNX\n") :]
    shell = section.split("```sh\n", 1)[1].split("```", 1)[0]
    assert "swindepth export --weights runs/demo/weights.safetensors --out model.onnx" in shell
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) <= 10
    shutil.copy(exported, tmp_path / "model.onnx")
    write_png(tmp_path / "frame.png", test_image(90, 160, 11))
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.startswith("median depth ")
