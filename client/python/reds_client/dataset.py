"""Writes REDS datasets (docs/DATASET_FORMAT.md) from Python, as reds::DatasetWriter does.

The one Python writer of the format: the Meta-World generator
(client/python/metaworld) and any other Python source of episodes use it.
Needs numpy and the standard library only (the PNG encoder is here), so it
runs where grpc and OpenCV are not installed: importing reds_client.dataset
does not load the gRPC client.

    from reds_client import dataset

    writer = dataset.DatasetWriter("data/push")        # created, or opened to append
    info = dataset.EpisodeInfo(task="push-v3", instructions=["...", "..."],
                               cameras=["corner"], labels=[0, 0, 1],
                               success=True, source="expert",
                               dense_reward=[0.1, 0.4, 10.0])
    episode_id = writer.add(info, {"corner": frames})   # frames: (T, H, W, 3) uint8 RGB

What it writes is what the C++ writer writes for the same episode:
episode.json and manifest.json byte for byte (sorted keys, two-space indent,
each dense reward as the shortest decimal that reads back as the same
float32), fresh ids `ep_%06d` one past the largest `ep_` number listed or on
disk, and the same crash safety: each episode is written into
`DIR/<id>.staging-<random>`, flushed to disk, renamed to `DIR/<id>`, then
manifest.json is replaced atomically. Frames are 8-bit RGB PNGs (their bytes
differ from OpenCV's, the pixels are the same).

Errors are DatasetError with .code, the absl code the C++ writer gives for the
same fault: INVALID_ARGUMENT (a rule of the format broken; the message names
the episode and the step or camera), ALREADY_EXISTS (an id already in the
dataset), FAILED_PRECONDITION (DIR is a file), INVALID_ARGUMENT for an
unreadable manifest. A DatasetWriter is for one thread and one process at a
time per folder.
"""

import ctypes
import dataclasses
import json
import math
import os
import re
import secrets
import shutil
import struct
import time
import zlib
from typing import Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

FORMAT_NAME = "reds-dataset"
FORMAT_VERSION = 1
SOURCES = ("expert", "rollout", "relabelled")
UNLABELLED = -1
# A staging folder older than this was left by a killed writer (as the C++
# kStaleStagingAge).
STALE_STAGING_SECONDS = 24 * 3600

_SAFE_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_ID_PREFIX = "ep_"
_MAX_NAME_LENGTH = 128


class DatasetError(Exception):
    """A refused episode or dataset folder.

    code: the absl status code name the C++ writer gives for the same fault
    ("INVALID_ARGUMENT", "ALREADY_EXISTS", "FAILED_PRECONDITION"); message:
    what was wrong. str(error) is "CODE: message".
    """

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


@dataclasses.dataclass
class EpisodeInfo:
    """Everything about an episode except its pixels (docs/DATASET_FORMAT.md).

    labels: one subtask index per step in [0, m) or -1 (m = len(instructions));
    non-decreasing over the labelled steps of an "expert" episode.
    failed_from: -1, or the first step of the failure phase.
    dense_reward: None (absent) or one finite number per step, stored as float32.
    id: "" for a fresh `ep_%06d` id. num_steps, height and width: 0 to take
    them from the frames given to DatasetWriter.add (any other value must
    match them).
    """

    task: str
    instructions: List[str]
    cameras: List[str]
    labels: List[int]
    success: bool
    source: str = "expert"
    failed_from: int = -1
    dense_reward: Optional[List[float]] = None
    id: str = ""
    num_steps: int = 0
    height: int = 0
    width: int = 0


def is_safe_name(name: str) -> bool:
    """The format's rule for ids and camera names (model/names.h)."""
    return (isinstance(name, str) and 0 < len(name) <= _MAX_NAME_LENGTH
            and _SAFE_NAME.fullmatch(name) is not None and not name.startswith("."))


def shortest_float32(value: float) -> float:
    """The shortest decimal (as a Python float) that reads back as float32(value).

    What the C++ writer stores for a dense reward: 0.25 or 1.37 rather than
    1.3700000047683716."""
    f32 = np.float32(value)
    for digits in range(1, 9):
        parsed = float("%.*g" % (digits, f32))
        if np.float32(parsed) == f32:
            return parsed
    return float(f32)  # exact; always reads back


def _bad(info: EpisodeInfo, what: str) -> DatasetError:
    return DatasetError("INVALID_ARGUMENT", f"episode '{info.id}': {what}")


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def validate_episode_info(info: EpisodeInfo) -> None:
    """Checks the rules of the format (as reds::ValidateEpisodeInfo); raises
    DatasetError(INVALID_ARGUMENT) naming the episode and the step."""
    if info.id and not is_safe_name(info.id):
        raise _bad(info, "id must be a folder name of [A-Za-z0-9_.-] not starting with '.'")
    if not isinstance(info.task, str):
        raise _bad(info, "task must be a string")
    if not info.instructions:
        raise _bad(info, "no subtask instructions")
    for i, text in enumerate(info.instructions):
        if not isinstance(text, str) or not text:
            raise _bad(info, f"instruction {i} is empty")
    if not info.cameras:
        raise _bad(info, "no cameras")
    if len(set(info.cameras)) != len(info.cameras):
        duplicate = next(c for c in info.cameras if info.cameras.count(c) > 1)
        raise _bad(info, f"duplicate camera '{duplicate}'")
    for cam in info.cameras:
        if not is_safe_name(cam):
            raise _bad(info, f"camera name '{cam}' must be a folder name of [A-Za-z0-9_.-] "
                             "not starting with '.'")
    if not _is_int(info.num_steps) or info.num_steps < 1:
        raise _bad(info, f"num_steps = {info.num_steps} (must be >= 1)")
    if not _is_int(info.height) or not _is_int(info.width) or info.height < 1 or info.width < 1:
        raise _bad(info, f"frame size {info.height}x{info.width} (must be >= 1x1)")
    if len(info.labels) != info.num_steps:
        raise _bad(info, f"{len(info.labels)} labels for num_steps = {info.num_steps}")
    if info.source not in SOURCES:
        raise _bad(info, f"unknown episode source '{info.source}' "
                         "(expected expert, rollout or relabelled)")
    m = len(info.instructions)
    last = UNLABELLED
    for t, label in enumerate(info.labels):
        if not _is_int(label):
            raise _bad(info, f"step {t}: label {label!r} is not an integer")
        if label < UNLABELLED or label >= m:
            raise _bad(info, f"step {t}: label {label} out of range [-1, {m})")
        if label == UNLABELLED:
            continue
        if info.source == "expert" and label < last:
            raise _bad(info, f"step {t}: label {label} after {last} "
                             "(expert labels must be non-decreasing)")
        last = label
    if not _is_int(info.failed_from) or info.failed_from < -1 or info.failed_from >= info.num_steps:
        raise _bad(info, f"failed_from = {info.failed_from} out of range [-1, {info.num_steps})")
    if not isinstance(info.success, (bool, np.bool_)):
        raise _bad(info, f"success must be a bool, got {info.success!r}")
    if info.dense_reward is not None and len(info.dense_reward) > 0:
        if len(info.dense_reward) != info.num_steps:
            raise _bad(info, f"{len(info.dense_reward)} dense rewards for num_steps = "
                             f"{info.num_steps} (give one per step or none)")
        for t, r in enumerate(info.dense_reward):
            if not math.isfinite(float(np.float32(r))):
                raise _bad(info, f"step {t}: dense reward {r} is not finite")


def episode_json(info: EpisodeInfo) -> str:
    """The text of <id>/episode.json for `info`, byte for byte as the C++ writer's."""
    j = {
        "id": info.id,
        "task": info.task,
        "instructions": list(info.instructions),
        "cameras": list(info.cameras),
        "num_steps": int(info.num_steps),
        "height": int(info.height),
        "width": int(info.width),
        "labels": [int(v) for v in info.labels],
        "failed_from": int(info.failed_from),
        "success": bool(info.success),
        "source": info.source,
    }
    # Absent (not empty) without one, as the C++ writer.
    if info.dense_reward is not None and len(info.dense_reward) > 0:
        j["dense_reward"] = [shortest_float32(r) for r in info.dense_reward]
    return json.dumps(j, sort_keys=True, indent=2, ensure_ascii=False) + "\n"


def manifest_json(ids: Sequence[str]) -> str:
    """The text of manifest.json listing `ids`, byte for byte as the C++ writer's."""
    j = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "episodes": list(ids)}
    return json.dumps(j, sort_keys=True, indent=2, ensure_ascii=False) + "\n"


def parse_manifest(text: str, path: str) -> List[str]:
    """The episode ids of a manifest's text, checked as the C++ reader checks
    them; DatasetError(INVALID_ARGUMENT) naming `path` otherwise."""
    try:
        j = json.loads(text)
    except ValueError as e:
        raise DatasetError("INVALID_ARGUMENT", f"{path}: bad JSON: {e}") from e
    if not isinstance(j, dict):
        raise DatasetError("INVALID_ARGUMENT", f"{path}: not a JSON object")
    if j.get("format") != FORMAT_NAME:
        raise DatasetError("INVALID_ARGUMENT", f"{path}: 'format' must be \"{FORMAT_NAME}\"")
    version = j.get("format_version")
    if not _is_int(version) or version != FORMAT_VERSION:
        raise DatasetError("INVALID_ARGUMENT", f"{path}: unsupported 'format_version' "
                                               f"(this writer writes {FORMAT_VERSION})")
    ids = j.get("episodes")
    if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise DatasetError("INVALID_ARGUMENT",
                           f"{path}: field 'episodes' is missing or not a list of strings")
    seen = set()
    for episode_id in ids:
        if not is_safe_name(episode_id):
            raise DatasetError("INVALID_ARGUMENT",
                               f"{path}: episode id '{episode_id}' is not a valid folder name")
        if episode_id in seen:
            raise DatasetError("INVALID_ARGUMENT", f"{path}: episode '{episode_id}' listed twice")
        seen.add(episode_id)
    return ids


# ----------------------------------------------------------------- PNG ----

def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def encode_png(rgb: np.ndarray, level: int = 6) -> bytes:
    """An 8-bit RGB PNG (colour type 2, no interlace) of a (H, W, 3) uint8 array.

    Each row is filtered with None, Sub or Up, whichever gives the smallest
    sum of absolute filtered bytes (the usual PNG heuristic); then zlib."""
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 \
            or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError("encode_png needs a (H, W, 3) uint8 array, got "
                         f"{getattr(rgb, 'dtype', type(rgb))} {getattr(rgb, 'shape', '')}")
    height, width, _ = rgb.shape
    rows = np.ascontiguousarray(rgb).reshape(height, width * 3)
    previous = np.zeros_like(rows)
    previous[1:] = rows[:-1]
    left = np.zeros_like(rows)
    left[:, 3:] = rows[:, :-3]
    candidates = np.stack([rows, rows - left, rows - previous])  # uint8 wrap-around = mod 256
    cost = np.abs(candidates.astype(np.int8).astype(np.int32)).sum(axis=2)  # (3, H)
    choice = cost.argmin(axis=0)  # 0 None, 1 Sub, 2 Up
    filtered = candidates[choice, np.arange(height)]
    raw = np.concatenate([choice.astype(np.uint8)[:, None], filtered], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header)
            + _png_chunk(b"IDAT", zlib.compress(raw, level)) + _png_chunk(b"IEND", b""))


# ------------------------------------------------------------- writing ----

def _id_number(name: str) -> int:
    """The number of an id "ep_NNNNNN", or -1 for any other name."""
    if not name.startswith(_ID_PREFIX):
        return -1
    digits = name[len(_ID_PREFIX):]
    if not digits or len(digits) > 12 or not digits.isdigit() or not digits.isascii():
        return -1
    return int(digits)


def _random_suffix() -> str:
    return secrets.token_hex(8)


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _sync_filesystem_of(path: str) -> None:
    """Flushes the file system holding `path` (one syncfs call rather than an
    fsync per frame, as the C++ writer). Best effort."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        syncfs = libc.syncfs
    except (OSError, AttributeError):
        os.sync()
        return
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        syncfs(fd)
    finally:
        os.close(fd)


def write_file_atomic(path: str, contents: str) -> None:
    """Writes `path.tmp-<random>`, fsyncs it and renames it over `path`."""
    tmp = f"{path}.tmp-{_random_suffix()}"
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(contents)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(os.path.dirname(os.path.abspath(path)))


def _frames_of(info: EpisodeInfo, frames) -> List[Sequence[np.ndarray]]:
    """The frames as one sequence of (H, W, 3) arrays per camera of info.cameras."""
    if isinstance(frames, Mapping):
        missing = [c for c in info.cameras if c not in frames]
        extra = [c for c in frames if c not in info.cameras]
        if missing or extra:
            raise _bad(info, f"frames are for cameras {sorted(frames)}, the episode has "
                             f"{list(info.cameras)}")
        per_camera = [frames[c] for c in info.cameras]
    else:
        per_camera = list(frames)
        if len(per_camera) != len(info.cameras):
            raise _bad(info, f"{len(per_camera)} camera(s) of frames for "
                             f"{len(info.cameras)} camera name(s)")
    return per_camera


class DatasetWriter:
    """Appends episodes to a dataset folder (created if missing).

    Opening reads and checks an existing manifest.json (DatasetError
    INVALID_ARGUMENT if it is not one) or writes an empty one. Not thread-safe;
    one writer per folder at a time.
    """

    def __init__(self, directory: str, png_level: int = 6):
        self.directory = directory
        self._png_level = png_level
        if os.path.exists(directory) and not os.path.isdir(directory):
            raise DatasetError("FAILED_PRECONDITION", f"{directory} exists and is not a folder")
        os.makedirs(directory, exist_ok=True)
        self._manifest_path = os.path.join(directory, "manifest.json")
        if os.path.exists(self._manifest_path):
            with open(self._manifest_path, encoding="utf-8") as f:
                self._ids = parse_manifest(f.read(), self._manifest_path)
        else:
            self._ids = []
            write_file_atomic(self._manifest_path, manifest_json(self._ids))
        # Fresh ids continue after the largest ep_ number listed or lying on
        # disk (an episode folder left by a crash before its manifest update).
        largest = max([_id_number(i) for i in self._ids] +
                      [_id_number(n) for n in os.listdir(directory)] + [-1])
        self._next_number = largest + 1

    @property
    def episode_ids(self) -> List[str]:
        """The manifest's episodes, in order."""
        return list(self._ids)

    def add(self, info: EpisodeInfo,
            frames: Union[Mapping[str, Sequence[np.ndarray]], Sequence[Sequence[np.ndarray]]]
            ) -> str:
        """Writes one episode and lists it in the manifest; returns its id.

        frames: per camera of info.cameras (a dict by name, or a list in that
        order) the T frames, each a (H, W, 3) uint8 R-G-B array, or one
        (T, H, W, 3) array. num_steps, height and width are taken from them
        when info leaves them 0. `info` is not modified; the id written is
        returned. When this returns, the episode is on disk and listed; on an
        error nothing is listed and the staging folder is removed.
        """
        info = dataclasses.replace(info, instructions=list(info.instructions),
                                   cameras=list(info.cameras), labels=list(info.labels),
                                   dense_reward=None if info.dense_reward is None
                                   else list(info.dense_reward))
        if not info.id:
            # Taken only once the episode is written: a refused episode does
            # not use up a number.
            number = self._next_number
            while f"{_ID_PREFIX}{number:06d}" in self._ids:
                number += 1
            info.id = f"{_ID_PREFIX}{number:06d}"
        per_camera = _frames_of(info, frames)
        first = per_camera[0] if per_camera else []
        first_frame = np.asarray(first[0]) if len(first) > 0 else None
        if info.num_steps == 0:
            info.num_steps = len(first)
        if first_frame is not None and first_frame.ndim == 3:
            if info.height == 0:
                info.height = int(first_frame.shape[0])
            if info.width == 0:
                info.width = int(first_frame.shape[1])
        validate_episode_info(info)
        if info.id in self._ids:
            raise DatasetError("ALREADY_EXISTS",
                               f"episode '{info.id}' already exists in {self.directory}")
        self._check_frames(info, per_camera)

        final_dir = os.path.join(self.directory, info.id)
        self._remove_stale_staging(info.id)
        staging = f"{final_dir}.staging-{_random_suffix()}"
        os.mkdir(staging)
        try:
            for cam, cam_frames in zip(info.cameras, per_camera):
                cam_dir = os.path.join(staging, cam)
                os.mkdir(cam_dir)
                for t in range(info.num_steps):
                    png = encode_png(np.asarray(cam_frames[t]), self._png_level)
                    with open(os.path.join(cam_dir, f"{t:06d}.png"), "wb") as f:
                        f.write(png)
            write_file_atomic(os.path.join(staging, "episode.json"), episode_json(info))
            _sync_filesystem_of(staging)
            self._commit(staging, final_dir)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        ids = self._ids + [info.id]
        write_file_atomic(self._manifest_path, manifest_json(ids))
        self._ids = ids
        number = _id_number(info.id)
        if number >= self._next_number:
            self._next_number = number + 1
        return info.id

    @staticmethod
    def _check_frames(info: EpisodeInfo, per_camera) -> None:
        for cam, cam_frames in zip(info.cameras, per_camera):
            if len(cam_frames) != info.num_steps:
                raise _bad(info, f"camera '{cam}': {len(cam_frames)} frame(s), expected "
                                 f"num_steps = {info.num_steps} (cameras must have equal length)")
            for t in range(info.num_steps):
                f = np.asarray(cam_frames[t])
                if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
                    raise _bad(info, f"camera '{cam}' step {t}: frame must be a (H, W, 3) uint8 "
                                     f"RGB array, got {f.dtype} {f.shape}")
                if f.shape[0] != info.height or f.shape[1] != info.width:
                    raise _bad(info, f"camera '{cam}' step {t}: frame is "
                                     f"{f.shape[0]}x{f.shape[1]}, expected "
                                     f"{info.height}x{info.width}")

    def _remove_stale_staging(self, episode_id: str) -> None:
        prefix = f"{episode_id}.staging-"
        now = time.time()
        for name in os.listdir(self.directory):
            if not name.startswith(prefix):
                continue
            path = os.path.join(self.directory, name)
            try:
                if now - os.stat(path).st_mtime >= STALE_STAGING_SECONDS:
                    shutil.rmtree(path, ignore_errors=True)
            except OSError:
                pass

    @staticmethod
    def _commit(staging: str, final_dir: str) -> None:
        """Renames `staging` to `final_dir`; an existing `final_dir` (left by a
        crash, not in the manifest) is moved aside first and removed after."""
        aside = None
        if os.path.lexists(final_dir):
            aside = f"{final_dir}.old-{_random_suffix()}"
            os.rename(final_dir, aside)
        try:
            os.rename(staging, final_dir)
        except OSError:
            if aside is not None:
                os.rename(aside, final_dir)
            raise
        _fsync_dir(os.path.dirname(os.path.abspath(final_dir)))
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)


def read_episode_info(directory: str, episode_id: str) -> Dict:
    """The parsed episode.json of one episode (a dict, as stored)."""
    with open(os.path.join(directory, episode_id, "episode.json"), encoding="utf-8") as f:
        return json.load(f)


def read_manifest(directory: str) -> List[str]:
    """The episode ids listed in DIR/manifest.json, checked."""
    path = os.path.join(directory, "manifest.json")
    with open(path, encoding="utf-8") as f:
        return parse_manifest(f.read(), path)
