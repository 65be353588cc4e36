"""Type stubs for the swindepth package (the native module's functions and the Model class)."""

import os
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt

__version__: str

Image = npt.NDArray[np.uint8]
"""An ``H x W x 3 uint8`` RGB image."""
DepthMap = npt.NDArray[np.float32]
"""An ``H x W float32`` map at the image's size."""
StrPath = Union[str, "os.PathLike[str]"]

class Model:
    """A checkpoint loaded for inference (eval mode) on one device."""

    @property
    def config(self) -> Dict[str, Any]:
        """The networks' configuration (architecture and input size), as in the checkpoint."""
    @property
    def input_size(self) -> Tuple[int, int]:
        """The network's input ``(height, width)``; images of any size are resized to it."""
    @property
    def has_pose(self) -> bool:
        """Whether the checkpoint holds a pose network (``pose`` needs one)."""
    @overload
    def disparity(self, image: Image) -> DepthMap: ...
    @overload
    def disparity(self, image: Sequence[Image]) -> List[DepthMap]: ...
    def disparity(self, image: Union[Image, Sequence[Image]]) -> Union[DepthMap, List[DepthMap]]:
        """The sigmoid disparity at the image's own size: exactly what
        ``swindepth predict --save-npy`` writes. A list runs through the network 16 images at a
        time; an image over 16384 pixels a side, or a list whose copies cannot fit this
        machine's memory, is a ``ValueError`` before anything is copied."""
    @overload
    def depth(self, image: Image) -> DepthMap: ...
    @overload
    def depth(self, image: Sequence[Image]) -> List[DepthMap]: ...
    def depth(self, image: Union[Image, Sequence[Image]]) -> Union[DepthMap, List[DepthMap]]:
        """Depth from the disparity as Monodepth2's ``disp_to_depth``, with the depth range the
        model was trained with (``--min-depth``/``--max-depth``, stored in the weights; 0.1 to
        100 for weights that store none): metres where the model was trained with known motion
        or depth supervision, relative otherwise."""
    def predict_files(
        self,
        input: StrPath,
        out: Optional[StrPath] = None,
        save_npy: bool = False,
        ply: bool = False,
        intrinsics: Optional[Tuple[float, float, float, float]] = None,
        batch: int = 1,
    ) -> Dict[str, Any]:
        """``swindepth predict`` with this model on an image, a folder of images or a video:
        the files the command line writes (``<stem>_disp.png``, ``.npy``, ``.ply``, a video's
        ``<stem>_depth.mp4``), byte for byte. Returns ``out``, ``written``, ``failed`` (each
        image that failed, with its error) and ``video``."""
    def pose(self, first: Image, second: Image) -> npt.NDArray[np.float64]:
        """The pose network on a frame pair: the 4x4 transform of the first frame's slot
        (as ``evaluate_pose.py`` takes it)."""
    def forward(self, x: npt.NDArray[np.float32]) -> List[npt.NDArray[np.float32]]:
        """The depth network on ``[B, 3, h, w]`` input in [0, 1] at ``input_size``: the sigmoid
        disparities at scales 1/1, 1/2, 1/4, 1/8, each ``[B, 1, h/2^s, w/2^s]``."""

def predict(
    weights: StrPath,
    input: StrPath,
    out: Optional[StrPath] = None,
    save_npy: bool = False,
    ply: bool = False,
    intrinsics: Optional[Tuple[float, float, float, float]] = None,
    batch: int = 1,
    post_process: bool = False,
    device: str = "flex",
    adapter: Optional[str] = None,
) -> Dict[str, Any]:
    """``swindepth predict --weights WEIGHTS --input INPUT`` with its flags as keywords: the
    same files, byte for byte (see ``Model.predict_files``)."""

def load(path: StrPath, device: str = "flex", adapter: Optional[str] = None, post_process: bool = False) -> Model:
    """Load one of our checkpoints (``swindepth train`` or ``import``) on ``flex`` (the CPU) or,
    in a build with the GPU feature, ``wgpu``/``vulkan`` on ``adapter``. ``post_process``:
    every disparity is blended with its mirror image's (Monodepth2's ``--post_process``)."""

def info(name: str = "swindepth") -> Dict[str, Any]:
    """An architecture's parameter counts and configuration (``swindepth info --json``)."""

def import_checkpoint(
    out: StrPath,
    format: str = "official",
    encoder: Optional[StrPath] = None,
    depth: Optional[StrPath] = None,
    pose_encoder: Optional[StrPath] = None,
    pose: Optional[StrPath] = None,
    no_top_down: bool = False,
    model: Optional[str] = None,
    height: int = 192,
    width: int = 640,
) -> Dict[str, Any]:
    """``swindepth import``: formats official, monodepth2 (trained models) and official-imagenet,
    torchvision, timm (pretrained encoders, with ``model``). Returns the configuration, the
    parameter counts and the parts written."""

def export_onnx(
    out: StrPath,
    weights: Optional[StrPath] = None,
    model: Optional[str] = None,
    height: int = 192,
    width: int = 640,
    pose: bool = False,
    scales: str = "all",
    overwrite: bool = False,
) -> Dict[str, Any]:
    """``swindepth export --format onnx``: the checkpoint ``weights`` (or a freshly initialised
    ``model`` of ``height`` x ``width``) as an ONNX file ``out`` (opset 17, dynamic batch;
    input ``image`` [batch, 3, H, W] RGB in [0, 1]; outputs ``disp_0`` .. ``disp_3``, or
    ``disp_0`` alone with ``scales="0"``, and ``depth``), with ``pose`` also the pose network
    as ``<stem>_pose.onnx``. Returns the files written, their sizes and the graph's size."""

def evaluate(
    gt: StrPath,
    disparities: Union[
        StrPath,
        npt.NDArray[np.float32],
        npt.NDArray[np.float64],
        Sequence[Union[npt.NDArray[np.float32], npt.NDArray[np.float64]]],
    ],
    split: str = "eigen",
    median_scaling: bool = True,
    pred_depth_scale: float = 1.0,
    kind: str = "scaled",
) -> Dict[str, Any]:
    """The KITTI evaluation (``swindepth eval --disps``) against a ground-truth npz
    (``export-gt`` or Monodepth2's): disparities as an ``(N, h, w)`` .npy, a folder of ``.npy``
    maps in name order, or arrays (float32, or float64 rounded to float32 as ``eval`` reads
    it). ``kind="scaled"``: ``evaluate_depth.py``'s scaled
    disparities; ``"sigmoid"``: the network's (``predict --save-npy``). Returns ``metrics``
    (the seven), ``images``, ``ratio_median``, ``ratio_std``."""

def main(argv: Optional[Sequence[StrPath]] = None) -> int:
    """Run the command line and return its exit code (0, 1 after an error, 2 for a usage
    error, 101 after an internal error: a bug, reported on stderr, never raised)."""

def console() -> None:
    """The ``swindepth`` console script."""
