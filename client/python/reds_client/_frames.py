"""Frames in, reds.v1.StepFrames out: checks, optional resizing, raw RGB.

A step's frames are given as one of:
  - a numpy uint8 array (H, W, 3), R-G-B: the one camera of a one-camera model;
  - a dict {camera name: frame}: named frames, any order;
  - a list or tuple of frames, or a (cameras, H, W, 3) array: positional, in the
    session's camera order (Session.cameras);
and each frame is either such an array (sent as RawImage) or the bytes of a
PNG or JPEG file (sent as Frame.encoded; the server decodes and checks it).

Arrays must be uint8 with 3 channels and, where the frame size is known,
exactly frame_size x frame_size; otherwise RedsError(INVALID_ARGUMENT) names
the camera and both sizes. With resize="area" (or True) or "nearest" arrays of
any size are resized to frame_size x frame_size first (the aspect ratio is not
kept: crop to a square first if it matters). Pure functions, thread-safe.
"""

import functools
from typing import Mapping, Optional, Sequence, Union

import grpc
import numpy as np

from reds_client._types import RedsError

RESIZE_MODES = ("area", "nearest")


def resize_mode(resize: Union[bool, str, None]) -> Optional[str]:
    """Normalises the `resize` argument: None/False = off, True = "area"."""
    if resize is None or resize is False:
        return None
    if resize is True:
        return "area"
    if resize in RESIZE_MODES:
        return resize
    raise ValueError(f"resize must be False, True, 'area' or 'nearest', not {resize!r}")


def _invalid(message: str) -> RedsError:
    return RedsError(grpc.StatusCode.INVALID_ARGUMENT, message)


@functools.lru_cache(maxsize=64)
def _area_weights(src: int, dst: int) -> np.ndarray:
    """(dst, src) weights: output pixel i averages the input pixels its cell
    [i * src / dst, (i + 1) * src / dst) covers, by overlap."""
    scale = src / dst
    weights = np.zeros((dst, src), dtype=np.float32)
    for i in range(dst):
        lo, hi = i * scale, (i + 1) * scale
        for j in range(int(np.floor(lo)), min(src, int(np.ceil(hi)))):
            weights[i, j] = min(hi, j + 1) - max(lo, j)
        weights[i] /= weights[i].sum()
    return weights


def resize_frame(frame: np.ndarray, size: int, mode: str = "area") -> np.ndarray:
    """`frame` (H, W, 3) uint8 resized to (size, size, 3) uint8.

    "area": each output pixel is the overlap-weighted mean of the input pixels
    under it (like OpenCV's INTER_AREA when shrinking). "nearest": the input
    pixel at the centre of each output pixel.
    """
    h, w = frame.shape[:2]
    if h == size and w == size:
        return frame
    if mode == "nearest":
        rows = np.minimum(((np.arange(size) + 0.5) * h / size).astype(np.int64), h - 1)
        cols = np.minimum(((np.arange(size) + 0.5) * w / size).astype(np.int64), w - 1)
        return np.ascontiguousarray(frame[rows[:, None], cols[None, :]])
    out = np.einsum("ij,jkc,lk->ilc", _area_weights(h, size), frame.astype(np.float32),
                    _area_weights(w, size), optimize=True)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _is_encoded(frame) -> bool:
    return isinstance(frame, (bytes, bytearray, memoryview))


def _check_array(frame, camera: str, frame_size: Optional[int],
                 resize: Optional[str]) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise _invalid(f"camera '{camera}': a frame must be a numpy uint8 array (H, W, 3) or "
                       f"PNG/JPEG bytes, not {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise _invalid(f"camera '{camera}': frames must be uint8 RGB (0..255), not {frame.dtype} "
                       f"(convert with (x * 255).astype(np.uint8) for floats in [0, 1])")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise _invalid(f"camera '{camera}': a frame must be (height, width, 3) RGB, not shape "
                       f"{tuple(frame.shape)}")
    if frame_size is not None and (frame.shape[0] != frame_size or frame.shape[1] != frame_size):
        if resize is None:
            raise _invalid(f"camera '{camera}': frame is {frame.shape[0]}x{frame.shape[1]} "
                           f"(height x width), the model expects {frame_size}x{frame_size}; "
                           f"resize it, or pass resize=True to let the client resize")
        frame = resize_frame(frame, frame_size, resize)
    return np.ascontiguousarray(frame)


def _to_frame(pb, frame, name: str, label: str, frame_size: Optional[int], resize: Optional[str]):
    """One reds.v1.Frame; `name` goes into Frame.camera ("" = positional)."""
    if _is_encoded(frame):
        if len(frame) == 0:
            raise _invalid(f"camera '{label}': empty encoded frame")
        return pb.Frame(camera=name, encoded=bytes(frame))
    array = _check_array(frame, label, frame_size, resize)
    return pb.Frame(camera=name,
                    raw=pb.RawImage(height=array.shape[0], width=array.shape[1], channels=3,
                                    data=array.tobytes()))


def to_step_frames(pb, frames, cameras: Optional[Sequence[str]], frame_size: Optional[int],
                   resize: Optional[str]):
    """The reds.v1.StepFrames of one step.

    Args:
      pb: the generated reward_pb2 module.
      frames: one step's frames in any form of the module docstring.
      cameras: the session's camera order, or None where it is not known
        (unary calls without cameras: the server checks the count).
      frame_size: the size arrays must have, or None (the server checks).
      resize: None, "area" or "nearest" (resize_mode()).
    Raises:
      RedsError(INVALID_ARGUMENT) for frames in a wrong form, count, camera
      set, dtype or size.
    """
    if isinstance(frames, Mapping):
        names = list(frames.keys())
        if cameras is not None:
            unknown = [n for n in names if n not in cameras]
            missing = [c for c in cameras if c not in frames]
            if unknown or missing:
                parts = []
                if unknown:
                    parts.append("unknown camera(s) " + ", ".join(f"'{n}'" for n in unknown))
                if missing:
                    parts.append("missing camera(s) " + ", ".join(f"'{c}'" for c in missing))
                raise _invalid(f"{'; '.join(parts)} (the session's cameras: {', '.join(cameras)})")
        return pb.StepFrames(frames=[_to_frame(pb, frames[n], str(n), str(n), frame_size, resize)
                                     for n in names])
    if _is_encoded(frames) or (isinstance(frames, np.ndarray) and frames.ndim == 3):
        items = [frames]
    elif isinstance(frames, np.ndarray) and frames.ndim == 4:
        items = list(frames)
    elif isinstance(frames, (list, tuple)):
        items = list(frames)
    else:
        raise _invalid("a step's frames must be an (H, W, 3) uint8 array, a dict {camera: frame} "
                       f"or a list of frames in camera order, not {type(frames).__name__}")
    if cameras is not None and len(items) != len(cameras):
        raise _invalid(f"{len(items)} frame(s) for {len(cameras)} camera(s) "
                       f"({', '.join(cameras)}): pass one frame per camera, as a dict "
                       f"{{camera: frame}} or a list in this order")
    labels = list(cameras) if cameras is not None else [f"#{i}" for i in range(len(items))]
    return pb.StepFrames(frames=[_to_frame(pb, f, "", labels[i], frame_size, resize)
                                 for i, f in enumerate(items)])
