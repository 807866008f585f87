"""Tests of reds_client.dataset, the Python dataset writer (docs/DATASET_FORMAT.md).

Runs on Debian's /usr/bin/python3 with numpy and OpenCV (python3-opencv, to
decode the PNGs independently); no Meta-World, no server. The C++ side is the
`reds` tool (REDS_BIN): its reader must accept what Python writes, and for
the same episodes the C++ writer (`reds relabel` copies expert episodes
unchanged, `reds synth` writes its own) must write the same metadata bytes.
Run by CTest as python_dataset (client/python/CMakeLists.txt).
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import unittest
from unittest import mock

import cv2
import numpy as np

from reds_client import dataset

REDS_BIN = os.environ.get("REDS_BIN", "")
SOURCE_TREE = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "..",
                                           "client", "python"))


def _frames(rng, steps, size, pattern=True):
    """(steps, size, size, 3) uint8 frames with noise, flat areas and gradients
    (so every PNG row filter gets chosen)."""
    f = rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8)
    if pattern:
        f[:, : size // 3] = 40
        ramp = np.arange(size, dtype=np.uint8)[None, None, :, None] * 3
        f[:, size // 3: 2 * size // 3] = ramp
    return f


def _decode(path):
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _info(labels, source="expert", failed_from=-1, dense=None, **kw):
    return dataset.EpisodeInfo(task=kw.get("task", "unit-task"),
                               instructions=kw.get("instructions", ["reach é.", "push.", "hold."]),
                               cameras=kw.get("cameras", ["front", "wrist"]), labels=labels,
                               success=kw.get("success", source == "expert"), source=source,
                               failed_from=failed_from, dense_reward=dense)


def _write_three(directory, rng):
    """Two experts and a rollout, two cameras, odd dense rewards and a non-ASCII
    instruction; returns the writer and [(id, info, frames)]."""
    w = dataset.DatasetWriter(directory)
    eps = []
    for k, (labels, source, ff) in enumerate([
            ([0, 0, 1, 1, 2, 2], "expert", -1),
            ([0, -1, 1, 2, 2, 2], "expert", -1),
            ([0, 1, 0, 1, 1, 1], "rollout", 3)]):
        frames = _frames(rng, 6, 24)
        dense = [0.1, 1 / 3, 1e-7, 2.0, 12345.679 + k, -0.0]
        info = _info(labels, source, ff, dense, success=source == "expert")
        eps.append((w.add(info, {"front": frames, "wrist": frames[:, ::-1]}), info, frames))
    return w, eps


def _run(args):
    p = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       timeout=300)
    if p.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({p.returncode}):\n{p.stdout[-3000:]}")
    return p.stdout


def _tiny_train(data, out):
    _run([REDS_BIN, "train", "--data", data, "--out", out, "--preset", "quick", "--steps", "2",
          "--batch", "4", "--epic_samples", "2", "--canonical_pool", "4", "--embed_dim", "32",
          "--layers", "1", "--heads", "2", "--conv_channels", "8,16", "--log_every", "2",
          "--eval_every", "2", "--threads", "1"])


class DatasetTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp(prefix="reds-py-dataset-")
        self.rng = np.random.default_rng(7)

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def test_writes_the_format(self):
        d = os.path.join(self.tmp, "data")
        w, eps = _write_three(d, self.rng)
        self.assertEqual([e[0] for e in eps], ["ep_000000", "ep_000001", "ep_000002"])
        self.assertEqual(dataset.read_manifest(d), ["ep_000000", "ep_000001", "ep_000002"])
        with open(os.path.join(d, "manifest.json"), encoding="utf-8") as f:
            self.assertEqual(json.load(f), {"format": "reds-dataset", "format_version": 1,
                                            "episodes": ["ep_000000", "ep_000001", "ep_000002"]})
        for episode_id, info, frames in eps:
            j = dataset.read_episode_info(d, episode_id)
            self.assertEqual(j["id"], episode_id)
            self.assertEqual(j["num_steps"], 6)
            self.assertEqual((j["height"], j["width"]), (24, 24))
            self.assertEqual(j["labels"], info.labels)
            self.assertEqual(j["source"], info.source)
            self.assertEqual(j["failed_from"], info.failed_from)
            self.assertEqual(j["instructions"][0], "reach é.")
            self.assertEqual([np.float32(v) for v in j["dense_reward"]],
                             [np.float32(v) for v in info.dense_reward])
            for t in range(6):
                np.testing.assert_array_equal(
                    _decode(os.path.join(d, episode_id, "front", f"{t:06d}.png")), frames[t])
                np.testing.assert_array_equal(
                    _decode(os.path.join(d, episode_id, "wrist", f"{t:06d}.png")),
                    frames[t][::-1])
        self.assertEqual(sorted(os.listdir(d)),
                         ["ep_000000", "ep_000001", "ep_000002", "manifest.json"])
        with open(os.path.join(d, "ep_000002", "episode.json"), encoding="utf-8") as f:
            text = f.read()
        self.assertIn('"dense_reward": [\n    0.1,\n    0.33333334,\n    1e-07,\n    2.0,\n',
                      text)
        self.assertTrue(text.endswith("}\n"))

    def test_shortest_float32(self):
        self.assertEqual(dataset.shortest_float32(0.1), 0.1)
        self.assertEqual(dataset.shortest_float32(1 / 3), 0.33333334)
        self.assertEqual(dataset.shortest_float32(1.3700000047683716), 1.37)
        self.assertEqual(dataset.shortest_float32(10), 10.0)
        for v in self.rng.normal(0, 100, 200):
            s = dataset.shortest_float32(v)
            self.assertEqual(np.float32(s), np.float32(v))

    def test_png_encoder_round_trips(self):
        for shape in [(1, 1), (3, 5), (64, 64), (17, 40)]:
            img = self.rng.integers(0, 256, shape + (3,), dtype=np.uint8)
            img[: shape[0] // 2] = np.arange(shape[1], dtype=np.uint8)[None, :, None]
            path = os.path.join(self.tmp, "x.png")
            with open(path, "wb") as f:
                f.write(dataset.encode_png(img))
            raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
            self.assertEqual(raw.dtype, np.uint8)
            self.assertEqual(raw.shape, shape + (3,))
            np.testing.assert_array_equal(cv2.cvtColor(raw, cv2.COLOR_BGR2RGB), img)
        with self.assertRaises(ValueError):
            dataset.encode_png(np.zeros((4, 4), np.uint8))
        with self.assertRaises(ValueError):
            dataset.encode_png(np.zeros((4, 4, 3), np.float32))

    def test_appends_and_continues_ids(self):
        d = os.path.join(self.tmp, "data")
        _write_three(d, self.rng)
        # An episode folder left by a crash before its manifest update.
        os.makedirs(os.path.join(d, "ep_000007"))
        w = dataset.DatasetWriter(d)
        self.assertEqual(w.episode_ids, ["ep_000000", "ep_000001", "ep_000002"])
        frames = _frames(self.rng, 2, 8)
        self.assertEqual(w.add(_info([0, 1]), [frames, frames]), "ep_000008")
        # An explicit id whose folder is left over from a crash is replaced.
        os.makedirs(os.path.join(d, "custom", "junk"))
        info = _info([0, 0])
        info.id = "custom"
        self.assertEqual(w.add(info, [frames, frames]), "custom")
        self.assertEqual(sorted(os.listdir(os.path.join(d, "custom"))),
                         ["episode.json", "front", "wrist"])
        self.assertEqual(dataset.read_manifest(d)[-2:], ["ep_000008", "custom"])
        with self.assertRaises(dataset.DatasetError) as e:
            w.add(info, [frames, frames])
        self.assertEqual(e.exception.code, "ALREADY_EXISTS")

    def test_refuses_what_the_format_forbids(self):
        d = os.path.join(self.tmp, "data")
        w = dataset.DatasetWriter(d)
        f3 = _frames(self.rng, 3, 8)
        cases = [
            (_info([0, 1, 0]), [f3, f3], "expert labels must be non-decreasing"),
            (_info([0, 1]), [f3, f3], "2 labels for num_steps = 3"),
            (_info([0, 3, 3]), [f3, f3], "label 3 out of range [-1, 3)"),
            (_info([0, 1, 1], failed_from=3), [f3, f3], "failed_from = 3 out of range"),
            (_info([0, 1, 1], dense=[0.0, float("nan"), 1.0]), [f3, f3], "not finite"),
            (_info([0, 1, 1], dense=[0.0, 1.0]), [f3, f3], "2 dense rewards for num_steps = 3"),
            (_info([0, 1, 1], source="teacher"), [f3, f3], "unknown episode source"),
            (_info([0, 1, 1], instructions=[]), [f3, f3], "no subtask instructions"),
            (_info([0, 0, 0], instructions=["a", ""]), [f3, f3], "instruction 1 is empty"),
            (_info([0, 1, 1], cameras=["front", "front"]), [f3, f3], "duplicate camera"),
            (_info([0, 1, 1], cameras=["../x", "wrist"]), [f3, f3], "camera name '../x'"),
            (_info([0, 1, 1]), [f3, _frames(self.rng, 3, 9)], "frame is 9x9, expected 8x8"),
            (_info([0, 1, 1]), [f3, _frames(self.rng, 2, 8)], "2 frame(s), expected"),
            (_info([0, 1, 1]), [f3, f3.astype(np.float32)], "uint8"),
            (_info([0, 1, 1]), {"front": f3}, "frames are for cameras"),
            (_info([0, True, 1]), [f3, f3], "is not an integer"),
        ]
        for info, frames, message in cases:
            with self.subTest(message=message):
                with self.assertRaises(dataset.DatasetError) as e:
                    w.add(info, frames)
                self.assertEqual(e.exception.code, "INVALID_ARGUMENT")
                self.assertIn(message, e.exception.message)
                self.assertIn("episode 'ep_000000'", e.exception.message)
        # Nothing was listed or left behind; the next good episode takes ep_000000.
        self.assertEqual(os.listdir(d), ["manifest.json"])
        self.assertEqual(w.add(_info([0, 1, 1]), [f3, f3]), "ep_000000")

    def test_folder_errors(self):
        path = os.path.join(self.tmp, "a_file")
        with open(path, "w") as f:
            f.write("x")
        with self.assertRaises(dataset.DatasetError) as e:
            dataset.DatasetWriter(path)
        self.assertEqual(e.exception.code, "FAILED_PRECONDITION")
        d = os.path.join(self.tmp, "bad")
        os.makedirs(d)
        for text, message in [("{", "bad JSON"), ('{"format": "x"}', "'format' must be"),
                              ('{"format": "reds-dataset", "format_version": 2, '
                               '"episodes": []}', "format_version"),
                              ('{"format": "reds-dataset", "format_version": 1, '
                               '"episodes": ["a", "a"]}', "listed twice")]:
            with open(os.path.join(d, "manifest.json"), "w") as f:
                f.write(text)
            with self.subTest(message=message):
                with self.assertRaises(dataset.DatasetError) as e:
                    dataset.DatasetWriter(d)
                self.assertEqual(e.exception.code, "INVALID_ARGUMENT")
                self.assertIn(message, e.exception.message)

    def test_a_failed_write_leaves_the_dataset_as_it_was(self):
        d = os.path.join(self.tmp, "data")
        w, _ = _write_three(d, self.rng)
        with open(os.path.join(d, "manifest.json"), "rb") as f:
            before = f.read()
        calls = {"n": 0}
        real = dataset.encode_png

        def failing(img, level=6):
            calls["n"] += 1
            if calls["n"] == 4:
                raise OSError(28, "No space left on device")
            return real(img, level)

        frames = _frames(self.rng, 3, 8)
        with mock.patch.object(dataset, "encode_png", failing):
            with self.assertRaises(OSError):
                w.add(_info([0, 1, 1]), [frames, frames])
        with open(os.path.join(d, "manifest.json"), "rb") as f:
            self.assertEqual(f.read(), before)
        self.assertEqual(sorted(os.listdir(d)),
                         ["ep_000000", "ep_000001", "ep_000002", "manifest.json"])
        # The refused episode used up no number.
        self.assertEqual(w.add(_info([0, 1, 1]), [frames, frames]), "ep_000003")

    def test_imports_without_grpc(self):
        # From the source tree, with grpc made unimportable: the dataset writer
        # loads, the gRPC client says what is missing when it is used.
        code = ("import sys; sys.modules['grpc'] = None\n"
                "from reds_client import dataset\n"
                "import reds_client\n"
                "try:\n"
                "    reds_client.Client\n"
                "except ImportError as e:\n"
                "    print('client needs', e.name)\n")
        env = dict(os.environ, PYTHONPATH=SOURCE_TREE)
        out = subprocess.run([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, timeout=60)
        self.assertEqual(out.returncode, 0, out.stdout)
        self.assertIn("client needs grpc", out.stdout)


@unittest.skipUnless(REDS_BIN, "REDS_BIN (the C++ reds tool) is not set")
class CppCompatibilityTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp(prefix="reds-py-dataset-cpp-")

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def test_cpp_reads_and_rewrites_the_same_bytes(self):
        d = os.path.join(self.tmp, "py")
        _, eps = _write_three(d, np.random.default_rng(3))
        model = os.path.join(self.tmp, "models", "m", "1")
        _tiny_train(d, model)  # the C++ reader, every frame decoded for the training cache
        out = os.path.join(self.tmp, "relabelled")
        _run([REDS_BIN, "relabel", "--model", model, "--data", d, "--out", out])
        for episode_id, info, frames in eps:
            with open(os.path.join(d, episode_id, "episode.json"), "rb") as f:
                ours = f.read()
            with open(os.path.join(out, episode_id, "episode.json"), "rb") as f:
                theirs = f.read()
            if info.source == "expert":  # copied unchanged by the C++ writer
                self.assertEqual(ours, theirs, episode_id)
            for cam in info.cameras:
                for t in range(6):
                    np.testing.assert_array_equal(
                        _decode(os.path.join(out, episode_id, cam, f"{t:06d}.png")),
                        _decode(os.path.join(d, episode_id, cam, f"{t:06d}.png")))
        with open(os.path.join(d, "manifest.json"), "rb") as f:
            ours = f.read()
        with open(os.path.join(out, "manifest.json"), "rb") as f:
            self.assertEqual(ours, f.read())

    def test_same_metadata_bytes_as_the_cpp_writer(self):
        d = os.path.join(self.tmp, "synth")
        _run([REDS_BIN, "synth", "--out", d, "--episodes", "3", "--suboptimal", "--size",
              "16", "--seed", "2", "--two_cameras"])
        ids = dataset.read_manifest(d)
        with open(os.path.join(d, "manifest.json"), encoding="utf-8") as f:
            self.assertEqual(dataset.manifest_json(ids), f.read())
        for episode_id in ids:
            with open(os.path.join(d, episode_id, "episode.json"), encoding="utf-8") as f:
                text = f.read()
            j = json.loads(text)
            info = dataset.EpisodeInfo(
                id=j["id"], task=j["task"], instructions=j["instructions"],
                cameras=j["cameras"], num_steps=j["num_steps"], height=j["height"],
                width=j["width"], labels=j["labels"], failed_from=j["failed_from"],
                success=j["success"], source=j["source"], dense_reward=j.get("dense_reward"))
            dataset.validate_episode_info(info)
            self.assertEqual(dataset.episode_json(info), text, episode_id)


if __name__ == "__main__":
    unittest.main()
