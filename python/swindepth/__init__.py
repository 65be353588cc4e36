"""swindepth: SwinDepth (Shim & Kim, ICRA 2023) self-supervised monocular depth, without PyTorch.

The Rust library through PyO3: load a checkpoint and predict disparity, depth and pose; import
official or Monodepth2 PyTorch checkpoints; export a model to ONNX; evaluate disparities on KITTI; run the whole command
line. Arrays are NumPy's: images ``H x W x 3 uint8`` (RGB), maps ``H x W float32``.

>>> import swindepth
>>> model = swindepth.load("weights.safetensors")          # doctest: +SKIP
>>> disp = model.disparity(image)                          # doctest: +SKIP

Errors raise ``FileNotFoundError`` (a missing file), ``PermissionError``/``OSError`` (other I/O)
or ``ValueError`` (bad content or arguments) with the command line's message; an internal
error (a bug) is a ``RuntimeError`` with its message, never a ``BaseException``. The computation
runs without the GIL, so other Python threads go on meanwhile.
"""

import os as _os
import sys as _sys

# Tensors burn loads without being told a device live on its default device: the CPU unless
# the caller chose otherwise (as the `swindepth` binary does before any thread exists).
_os.environ.setdefault("BURN_DEVICE", "flex")

from ._swindepth import (  # noqa: E402
    Model,
    __version__,
    evaluate,
    export_onnx,
    import_checkpoint,
    info,
    load,
    predict,
)
from ._swindepth import main as _main  # noqa: E402

__all__ = ["Model", "load", "info", "import_checkpoint", "export_onnx", "evaluate", "predict", "main", "__version__"]


def main(argv=None):
    """Run the command line (``swindepth ARGS...``) and return its exit code.

    ``argv`` defaults to ``sys.argv[1:]``. Output goes to the process's stdout and stderr
    (not to ``sys.stdout``); ``--help`` prints and returns 0, a usage error returns 2.
    """
    if argv is None:
        argv = _sys.argv[1:]
    return _main([_os.fspath(a) if isinstance(a, _os.PathLike) else str(a) for a in argv])


def console():
    """The ``swindepth`` console script."""
    _sys.exit(main())
