"""Tests of the live Meta-World client (reds_metaworld live, docs/METAWORLD.md).

A tiny model is trained on two short push episodes written by `generate`
(an expert and a rollout) and served by a real reds-server on 127.0.0.1; the
live client then runs the same two episodes from their seeds, streaming each
frame through a Score session. Its CSV must hold one row per frame with the
episode's labels and dense reward as `generate` wrote them, stream steps (a
server time on every row), and the rewards, subtasks and failure flags that
ScoreEpisode gives for the dataset's frames; the plot and the video must have
their sizes and a frame per step; bad flags, an unknown model and a model with
cameras Meta-World lacks get their exit codes.

Needs the Meta-World extra (scripts/install-deps.sh --metaworld), REDS_BIN,
REDS_SERVER_BIN and the generated stubs on PYTHONPATH. Run by CTest as
metaworld_live with Debian's python3: without .venv-metaworld it exits 77,
which CTest reports as skipped; with it, it runs itself again under
.venv-metaworld/bin/python.
"""

import os
import subprocess
import sys

SKIP = 77
_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.abspath(os.path.join(_HERE, "..", "..", ".."))
VENV_PYTHON = os.environ.get("REDS_METAWORLD_PYTHON",
                             os.path.join(_ROOT, ".venv-metaworld", "bin", "python"))
# reds_metaworld runs from the source tree with the source tree's reds_client
# (the venv's .pth file); the generated reds.v1 stubs come from PYTHONPATH
# (the build). The source package goes first so a stale build copy of
# reds_client cannot shadow it.
_SOURCE_PATH = os.path.join(_ROOT, "client", "python")


def _in_venv() -> bool:
    return os.path.realpath(sys.prefix) == os.path.realpath(
        os.path.dirname(os.path.dirname(VENV_PYTHON)))


if not _in_venv():
    if not os.path.exists(VENV_PYTHON):
        print(f"SKIP: no Meta-World environment at {VENV_PYTHON} "
              "(scripts/install-deps.sh --metaworld makes it)")
        sys.exit(SKIP)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [_SOURCE_PATH] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    os.execv(VENV_PYTHON, [VENV_PYTHON, os.path.abspath(__file__)] + sys.argv[1:])

import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import unittest  # noqa: E402

os.environ.setdefault("MUJOCO_GL", "egl")

try:
    import cv2  # noqa: E402
    import grpc  # noqa: E402,F401
except ImportError as e:
    raise SystemExit(f"FAIL: {VENV_PYTHON} lacks the live client's packages ({e}): run "
                     "scripts/install-deps.sh --metaworld to bring it to the pins")
import numpy as np  # noqa: E402

sys.path.insert(0, _HERE)
import server_fixture as fx  # noqa: E402
import reds_client  # noqa: E402
from reds_metaworld import live, plot  # noqa: E402

MODEL = "mw-push"
OTHER_MODEL = "synth"   # cameras front and wrist: not Meta-World's
STEPS = 45              # push experts solve by step ~35
EXPERT_SEED = 0
ROLLOUT_SEED = 1000

_tmp = None
_server = None
_data = None
_episodes = {}  # policy -> (episode.json, [PNG bytes per frame])


def _run(args, timeout=600):
    return subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          timeout=timeout)


def _mw(*args):
    return _run([sys.executable, "-m", "reds_metaworld", *args])


def _tiny_train(data, out):
    p = _run([fx.REDS_BIN, "train", "--data", data, "--out", out, "--preset", "quick",
              "--steps", "2", "--batch", "4", "--epic_samples", "2", "--canonical_pool", "4",
              "--embed_dim", "32", "--layers", "1", "--heads", "2", "--conv_channels", "8,16",
              "--log_every", "2", "--eval_every", "2", "--threads", "1"])
    if p.returncode != 0:
        raise AssertionError(f"reds train failed ({p.returncode}):\n{p.stderr[-3000:]}")


def setUpModule():
    global _tmp, _server, _data
    _tmp = tempfile.mkdtemp(prefix="reds-metaworld-live-test-")
    _data = os.path.join(_tmp, "data")
    for policy, seed, extra in (("expert", EXPERT_SEED, []),
                                ("suboptimal", ROLLOUT_SEED, ["--modes", "stop"])):
        p = _mw("generate", "--task", "push", "--episodes", "1", "--policy", policy,
                "--seed", str(seed), "--out", _data, "--max_steps", str(STEPS), *extra)
        if p.returncode != 0:
            raise AssertionError(f"generate {policy} failed ({p.returncode}):\n{p.stderr}")
    with open(os.path.join(_data, "metaworld_episodes.jsonl"), encoding="utf-8") as f:
        for line in f:
            side = json.loads(line)
            folder = os.path.join(_data, side["id"])
            with open(os.path.join(folder, "episode.json"), encoding="utf-8") as e:
                meta = json.load(e)
            pngs = []
            for t in range(meta["num_steps"]):
                with open(os.path.join(folder, "corner", f"{t:06d}.png"), "rb") as png:
                    pngs.append(png.read())
            _episodes[side["policy"]] = (meta, pngs)
    repository = os.path.join(_tmp, "models")
    _tiny_train(_data, os.path.join(repository, MODEL, "1"))
    synth = os.path.join(_tmp, "synth")
    p = _run([fx.REDS_BIN, "synth", "--out", synth, "--episodes", "3", "--size", "32",
              "--seed", "1", "--two_cameras"])
    if p.returncode != 0:
        raise AssertionError(f"reds synth failed:\n{p.stderr[-3000:]}")
    _tiny_train(synth, os.path.join(repository, OTHER_MODEL, "1"))
    _server = fx.Server(repository, os.path.join(_tmp, "server.log")).wait_ready()


def tearDownModule():
    if _server is not None:
        _server.stop()
    if _tmp:
        shutil.rmtree(_tmp, ignore_errors=True)


def _live(out, *args):
    return _mw("live", "--server", _server.address, "--task", "push", "--max_steps", str(STEPS),
               "--out", out, *args)


def _rows(out):
    with open(os.path.join(out, "steps.csv"), newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == live.CSV_COLUMNS, reader.fieldnames
        return list(reader)


class LiveEpisodeTest(unittest.TestCase):
    def check_episode(self, policy, flags, monotonic):
        out = os.path.join(_tmp, f"live-{policy}")
        p = _live(out, "--model", MODEL, *flags, *(["--monotonic"] if monotonic else []))
        self.assertEqual(p.returncode, 0, p.stdout + p.stderr)
        meta, pngs = _episodes[policy]
        n = meta["num_steps"]
        self.assertEqual(n, STEPS + 1)
        self.assertIn(f"model {MODEL} version 1 (cameras corner, 64x64", p.stdout)
        self.assertIn(f"episode: {n} steps, {'solved' if meta['success'] else 'not solved'}",
                      p.stdout)
        self.assertIn("control loop: send -> reply p50", p.stdout)
        self.assertEqual(p.stdout.count("\nstep "), n)  # a line per step
        rows = _rows(out)
        self.assertEqual([int(r["step"]) for r in rows], list(range(n)))
        # The episode `generate` wrote for the same seed, frame for frame.
        self.assertEqual([int(r["true_subtask"]) for r in rows], meta["labels"])
        np.testing.assert_allclose([float(r["dense_reward"]) for r in rows],
                                   meta["dense_reward"], atol=2e-6)
        failed_from = meta["failed_from"]
        self.assertEqual([int(r["in_failure_phase"]) for r in rows],
                         [int(0 <= failed_from <= t) for t in range(n)])
        # Stream steps, each answered by the server as it was sent.
        self.assertTrue(all(int(r["server_us"]) > 0 for r in rows))
        self.assertTrue(all(float(r["latency_ms"]) > 0 for r in rows))
        # The rewards of the dataset's frames, scored in one ScoreEpisode call.
        with reds_client.Client(_server.address) as client:
            scored = client.score_episode(MODEL, pngs, monotonic=monotonic,
                                          instructions=meta["instructions"])
        # The stream and ScoreEpisode batch the windows differently (float32
        # sums in another order: ~1e-6 apart); the normalised reward divides
        # by the model's reward range, narrow for a 2-step model.
        np.testing.assert_allclose([float(r["raw_reward"]) for r in rows],
                                   [s.raw_reward for s in scored], atol=1e-5)
        np.testing.assert_allclose([float(r["reward"]) for r in rows],
                                   [s.reward for s in scored], atol=5e-4)
        self.assertEqual([int(r["subtask"]) for r in rows], [s.subtask for s in scored])
        self.assertEqual([int(r["failed"]) for r in rows], [int(s.failed) for s in scored])
        # The plot and the video.
        img = cv2.imread(os.path.join(out, "reward.png"))
        self.assertEqual(img.shape, (420, 900, 3))
        self.assertGreater(float(img.std()), 10.0)
        video = cv2.VideoCapture(os.path.join(out, "episode.mp4"))
        self.assertTrue(video.isOpened())
        self.assertEqual(int(video.get(cv2.CAP_PROP_FRAME_COUNT)), n)
        ok, frame = video.read()
        self.assertTrue(ok)
        self.assertEqual(frame.shape[:2], (384 + 3 * 20 + 12, 384))
        return meta

    def test_expert_streams_the_generated_episode(self):
        meta = self.check_episode("expert", ["--policy", "expert", "--seed", str(EXPERT_SEED)],
                                  monotonic=False)
        self.assertTrue(meta["success"])

    def test_rollout_with_the_monotonic_cursor(self):
        self.check_episode("suboptimal", ["--policy", "suboptimal", "--seed", str(ROLLOUT_SEED),
                                          "--modes", "stop"], monotonic=True)


class LiveErrorsTest(unittest.TestCase):
    def test_unknown_model_is_an_rpc_error(self):
        p = _live(os.path.join(_tmp, "none"), "--model", "no-such-model", "--quiet")
        self.assertEqual(p.returncode, live.EXIT_RPC, p.stdout + p.stderr)
        self.assertIn("NOT_FOUND", p.stderr)
        self.assertFalse(os.path.exists(os.path.join(_tmp, "none")))

    def test_a_model_without_meta_world_cameras_is_bad_usage(self):
        p = _live(os.path.join(_tmp, "synth"), "--model", OTHER_MODEL, "--quiet")
        self.assertEqual(p.returncode, live.EXIT_USAGE, p.stdout + p.stderr)
        self.assertIn("cameras front,wrist", p.stderr)

    def test_bad_flags(self):
        for flags, message in ((["--task", "no-such-task"], "no-such-task"),
                               (["--label", "stable", "--version", "1"], "not both"),
                               (["--max_steps", "0"], "--max_steps"),
                               (["--policy", "suboptimal", "--modes", "sideways"], "sideways"),
                               (["--deadline", "0"], "--deadline")):
            with self.subTest(flags=flags):
                p = _live(os.path.join(_tmp, "bad"), "--model", MODEL, *flags)
                self.assertEqual(p.returncode, live.EXIT_USAGE, p.stdout + p.stderr)
                self.assertIn(message, p.stderr)


class PlotTest(unittest.TestCase):
    def test_plot_size_and_refusals(self):
        reward = np.linspace(0.0, 1.0, 30)
        img = plot.draw_reward_plot(reward, title="t", subtask_names=["a", "b"],
                                    true_subtask=[0] * 15 + [1] * 15,
                                    inferred_subtask=[0] * 10 + [1] * 20, failed_from=20,
                                    confidence=[None] * 5 + [0.5] * 25, width=600, height=300)
        self.assertEqual(img.shape, (300, 600, 3))
        self.assertEqual(img.dtype, np.uint8)
        # The failure phase is greyed: the band's colour blended with grey.
        band = plot.band_color(1)
        self.assertNotEqual(tuple(int(v) for v in img[150, 590]), band)
        with self.assertRaises(ValueError):
            plot.draw_reward_plot([])
        with self.assertRaises(ValueError):
            plot.draw_reward_plot(reward, true_subtask=[0, 1])
        with self.assertRaises(ValueError):
            plot.draw_reward_plot(reward, width=100)

    def test_band_colours_are_the_cpp_plots(self):
        # model/plot.cc: a third of the hue on white, BGR.
        self.assertEqual(plot.band_color(0), (230, 210, 181))
        self.assertEqual(plot.strong_color(1), (14, 127, 255))

    def test_captioned_frame(self):
        rgb = np.zeros((64, 64, 3), np.uint8)
        rgb[..., 0] = 255  # red
        frame = plot.captioned_frame(rgb, [("x", (0, 0, 0))] * 2, 0.5, size=128)
        self.assertEqual(frame.shape, (128 + 2 * 20 + 12, 128, 3))
        self.assertEqual(tuple(int(v) for v in frame[64, 64]), (0, 0, 255))  # BGR
        self.assertEqual(tuple(int(v) for v in frame[2, 10]), (60, 160, 60))  # the bar
        self.assertEqual(tuple(int(v) for v in frame[2, 100]), (220, 220, 220))


if __name__ == "__main__":
    unittest.main()
