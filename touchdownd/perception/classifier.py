"""The terrain classifier: a quantised U-Net run by the LiteRT interpreter, and its post-processing.

**Inference** (``TerrainClassifier``): a full-integer TFLite model (grey
512x512 in, two softmax channels out: safe, danger) run by ``ai_edge_litert``
(the maintained successor of tflite-runtime, same Interpreter API), or by
``tflite_runtime`` where only that is installed; optionally on a Coral Edge
TPU (``libedgetpu.so.1``), falling back to the CPU, said once, when its
delegate cannot load. The frame is resized to the model's input and scaled
once to [0, 1] (the source's script divided by 255 twice), then quantised
by the model's own input scale and zero point.

**Post-processing** (SPEC.md §4.2), pure functions on the safe probability
map ``p_safe`` (float32 in [0, 1], image rows and columns):

* E1 ``join_danger``: a 15x15 box blur, so that sparse danger pixels join
  into regions (blurring the safe probability blurs the danger one: they
  add to one);
* E2 ``temporal_mean``: the mean over the last 5 frames' maps;
* ``safe_pixels``: safe where the safe probability reaches 0.6 and the
  danger probability stays below 0.4, i.e. ``p_safe >= 0.6`` (the source's
  tuned thresholds; 0.5/0.5 naive). Every other pixel counts as danger;
* ``central_region_safe``: the frame is safe when more than half of the
  central 100x100 px region (of a 512x512 map) is safe;
* ``site_safe``: a site is safe when more than half of its frames (a 10 s
  clip) were.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

log = logging.getLogger(__name__)

EDGETPU_LIBRARY = "libedgetpu.so.1"
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
# the shipped models (touchdownd/models/MODEL.md): the colour U-Net, the better one (docs/classifier.md),
# and the grey one, for grey frames (a mono or thermal camera; a survey rendered grey)
COLOUR_MODEL = MODELS_DIR / "terrain-unet-colour-int8.tflite"
GREY_MODEL = MODELS_DIR / "terrain-unet-int8.tflite"
DEFAULT_MODEL = COLOUR_MODEL


@dataclass(frozen=True)
class PostProcessing:
    """The source's post-processing parameters (px of a 512x512 map, frames, probabilities)."""

    blur_px: int = 15
    history_frames: int = 5
    safe_threshold: float = 0.6
    danger_threshold: float = 0.4
    region_px: int = 100
    region_safe_share: float = 0.5
    site_safe_fraction: float = 0.5


def join_danger(p_safe: np.ndarray, kernel_px: int = 15) -> np.ndarray:
    """E1: box blur of the probability map (kernel ``kernel_px``; edges replicated)."""
    if kernel_px <= 1:
        return p_safe.astype(np.float32)
    return cv2.blur(p_safe.astype(np.float32), (kernel_px, kernel_px), borderType=cv2.BORDER_REPLICATE)


def temporal_mean(maps: Sequence[np.ndarray]) -> np.ndarray:
    """E2: the mean of the last frames' maps (the caller keeps the last ``history_frames``)."""
    if not maps:
        raise ValueError("temporal_mean: no maps")
    return np.mean(np.stack([np.asarray(m, np.float32) for m in maps]), axis=0)


def safe_pixels(p_safe: np.ndarray, pp: PostProcessing = PostProcessing()) -> np.ndarray:
    """bool: safe where p_safe >= safe_threshold and p_danger = 1 - p_safe < danger_threshold."""
    return (p_safe >= pp.safe_threshold) & ((1.0 - p_safe) < pp.danger_threshold)


def central_region(shape: tuple[int, int], region_px: int) -> tuple[slice, slice]:
    """The central square of ``region_px`` (scaled from a 512-px map to ``shape``)."""
    h, w = shape
    rh, rw = max(1, round(region_px * h / 512)), max(1, round(region_px * w / 512))
    return slice((h - rh) // 2, (h - rh) // 2 + rh), slice((w - rw) // 2, (w - rw) // 2 + rw)


def central_region_safe(safe: np.ndarray, pp: PostProcessing = PostProcessing()) -> tuple[bool, float]:
    """Is the central region safe in this frame (more than ``region_safe_share`` of it), and its share."""
    share = float(safe[central_region(safe.shape, pp.region_px)].mean())
    return share > pp.region_safe_share, share


def site_safe(frame_safe: Sequence[bool], pp: PostProcessing = PostProcessing()) -> tuple[bool, float]:
    """A site's verdict over a clip: the fraction of safe frames, safe when above ``site_safe_fraction``."""
    if not frame_safe:
        return False, 0.0
    f = float(np.mean(frame_safe))
    return f > pp.site_safe_fraction, f


class FrameDecider:
    """The per-frame chain E1 -> E2 -> thresholds -> central region, keeping the E2 history.

    Not pure (it keeps the history), but it holds nothing else: ``reset()``
    when the camera moves to another site.
    """

    def __init__(self, pp: PostProcessing = PostProcessing()) -> None:
        self.pp = pp
        self._history: list[np.ndarray] = []

    def reset(self) -> None:
        self._history.clear()

    def __call__(self, p_safe: np.ndarray) -> tuple[bool, float, np.ndarray]:
        """(central region safe, its safe share, the safe-pixel mask) for one frame's map."""
        self._history.append(join_danger(p_safe, self.pp.blur_px))
        del self._history[: -self.pp.history_frames]
        safe = safe_pixels(temporal_mean(self._history), self.pp)
        ok, share = central_region_safe(safe, self.pp)
        return ok, share, safe


def _interpreter_api() -> tuple[Any, Any, str]:
    try:
        from ai_edge_litert.interpreter import Interpreter, load_delegate

        return Interpreter, load_delegate, "ai_edge_litert"
    except ImportError:
        pass
    try:
        from tflite_runtime.interpreter import Interpreter, load_delegate  # type: ignore[import-not-found]

        return Interpreter, load_delegate, "tflite_runtime"
    except ImportError as e:
        raise RuntimeError(
            "no TFLite interpreter: install ai-edge-litert (pip install ai-edge-litert) or tflite-runtime"
        ) from e


class TerrainClassifier:
    """Runs a TFLite segmentation model on grey frames (or BGR colour frames, for a model whose input
    has three channels: ``channels``); ``predict`` returns the safe probability map.

    With no ``model_path``: the shipped pair. Colour frames go to the colour model
    (``COLOUR_MODEL``, ``path``), grey frames to the grey one (``GREY_MODEL``, loaded at the first
    grey frame), so the default works with a colour or a mono camera; ``accepts_grey`` says so.
    A named colour model takes colour frames only."""

    def __init__(self, model_path: str | Path | None = None, edgetpu: bool = False, threads: int = 1) -> None:
        self.shipped = not model_path
        path = Path(model_path) if model_path else DEFAULT_MODEL
        if not path.is_file():
            raise FileNotFoundError(f"terrain classifier model {path}: no such file")
        Interpreter, load_delegate, self.runtime = _interpreter_api()
        delegates = []
        self.device = "cpu"
        self._edgetpu, self._threads = edgetpu, threads
        self._grey: TerrainClassifier | None = None  # the shipped pair's grey model, once needed
        if edgetpu:
            try:
                delegates = [load_delegate(EDGETPU_LIBRARY)]
                self.device = "edgetpu"
            except (OSError, ValueError) as e:
                log.warning("Edge TPU delegate %s did not load (%s): running on the CPU", EDGETPU_LIBRARY, e)
        try:
            self._it = Interpreter(model_path=str(path), experimental_delegates=delegates or None, num_threads=threads)
            self._it.allocate_tensors()
        except (ValueError, RuntimeError) as e:
            raise ValueError(f"terrain classifier model {path}: not a model this runtime can run ({e})") from e
        self.path = path
        inp = self._it.get_input_details()[0]
        out = self._it.get_output_details()[0]
        if len(inp["shape"]) != 4 or inp["shape"][3] not in (1, 3) or out["shape"][-1] != 2:
            raise ValueError(
                f"{path}: expected grey (1, H, W, 1) or colour (1, H, W, 3) in and 2 classes out, got "
                f"{inp['shape']} -> {out['shape']}"
            )
        self._in, self._out = inp, out
        self.channels = int(inp["shape"][3])
        self.input_size = (int(inp["shape"][2]), int(inp["shape"][1]))  # (w, h)
        self.accepts_grey = self.channels == 1 or self.shipped

    def model_for(self, colour: bool) -> Path:
        """The model file that classifies frames with colour (``colour``) or grey ones."""
        return GREY_MODEL if self.shipped and not colour else self.path

    def _grey_model(self) -> TerrainClassifier:
        """The shipped pair's grey model (``GREY_MODEL``), loaded at the first grey frame."""
        if self._grey is None:
            self._grey = TerrainClassifier(GREY_MODEL, self._edgetpu, self._threads)
            if self._grey.input_size != self.input_size:
                raise ValueError(f"{GREY_MODEL}: input {self._grey.input_size}, the colour model's {self.input_size}")
        return self._grey

    def _quantise(self, x01: np.ndarray) -> np.ndarray:
        dtype = self._in["dtype"]
        scale, zero = self._in["quantization"]
        if dtype == np.float32 or scale == 0:
            return x01.astype(np.float32)
        info = np.iinfo(dtype)
        return np.clip(np.round(x01 / scale + zero), info.min, info.max).astype(dtype)

    def predict(self, gray: np.ndarray) -> np.ndarray:
        """Safe probability (float32 [0, 1]) at the model's input size, for a uint8 frame of any size:
        grey (H, W), or BGR (H, W, 3) for a colour model (``channels`` 3); the shipped pair takes both."""
        if self.channels == 3 and self.shipped and gray.ndim == 2:
            return self._grey_model().predict(gray)
        if self.channels == 1 and (gray.ndim != 2 or gray.dtype != np.uint8):
            raise ValueError(f"terrain classifier: expected a 2-D uint8 grey frame, got {gray.dtype} {gray.shape}")
        if self.channels == 3 and (gray.ndim != 3 or gray.shape[2] != 3 or gray.dtype != np.uint8):
            raise ValueError(
                f"terrain classifier {self.path.name}: a colour model, expected a uint8 BGR (H, W, 3) frame, "
                f"got {gray.dtype} {gray.shape}"
            )
        img = gray
        if (img.shape[1], img.shape[0]) != self.input_size:
            img = cv2.resize(img, self.input_size, interpolation=cv2.INTER_AREA)
        x = self._quantise(img.astype(np.float32) / 255.0)
        x = x[None, :, :, None] if self.channels == 1 else x[None]
        self._it.set_tensor(self._in["index"], x)
        self._it.invoke()
        y = self._it.get_tensor(self._out["index"])[0]
        scale, zero = self._out["quantization"]
        if y.dtype != np.float32 and scale != 0:
            y = (y.astype(np.float32) - zero) * scale
        return np.clip(y[..., 0].astype(np.float32), 0.0, 1.0)
