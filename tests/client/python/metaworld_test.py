"""Tests of the Meta-World dataset writer (client/python/metaworld, docs/METAWORLD.md).

Short episodes of two tasks (push, drawer-open; an expert and a perturbed
rollout each) are written through the command line, then replayed from their
seeds and recorded actions in an environment made here: every frame must be
that environment's render, every dense reward its reward, every label the
paper's conditions computed here from the environment's own reward terms
(latched for experts, honest for rollouts), and the C++ reader (REDS_BIN) must
take the dataset.

Needs the Meta-World extra (scripts/install-deps.sh --metaworld). Run by CTest
as metaworld_writer with Debian's python3: without .venv-metaworld it exits
77, which CTest reports as skipped (SKIP_RETURN_CODE); with it, it runs itself
again under .venv-metaworld/bin/python.
"""

import json
import os
import subprocess
import sys

SKIP = 77
_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.abspath(os.path.join(_HERE, "..", "..", ".."))
VENV_PYTHON = os.environ.get("REDS_METAWORLD_PYTHON",
                             os.path.join(_ROOT, ".venv-metaworld", "bin", "python"))


def _in_venv() -> bool:
    return os.path.realpath(sys.prefix) == os.path.realpath(
        os.path.dirname(os.path.dirname(VENV_PYTHON)))


if not _in_venv():
    if not os.path.exists(VENV_PYTHON):
        print(f"SKIP: no Meta-World environment at {VENV_PYTHON} "
              "(scripts/install-deps.sh --metaworld makes it)")
        sys.exit(SKIP)
    os.execv(VENV_PYTHON, [VENV_PYTHON, os.path.abspath(__file__)] + sys.argv[1:])

import shutil  # noqa: E402
import tempfile  # noqa: E402
import unittest  # noqa: E402
import warnings  # noqa: E402

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402
from PIL import Image  # noqa: E402

from reds_client import dataset  # noqa: E402
from reds_metaworld import runner, tasks  # noqa: E402

REDS_BIN = os.environ.get("REDS_BIN", "")
SIZE = 64

# The paper's conditions, written out here from the environments'
# compute_reward tuples (push: reward, tcp_to_obj, tcp_opened, target_to_obj,
# ...; drawer-open: reward, gripper_error, gripped, handle_error, ...).
CONDITIONS = {
    "push-v3": lambda q: [q[1] <= 0.03, q[3] <= 0.05],
    "drawer-open-v3": lambda q: [q[1] <= 0.03, q[3] <= 0.03],
}
INSTRUCTIONS = {
    "push-v3": ["a robot arm grabbing the red cube.",
                "a robot arm pushing the grabbed red cube to the green target point.",
                "a robot arm holding the grabbed red cube near the green target point."],
    "drawer-open-v3": [
        "a robot arm grabbing the drawer handle.",
        "a robot arm opening a drawer to the green target point.",
        "a robot arm holding the drawer handle near the green target point after opening."],
}
# (task, policy, seed, steps, extra flags)
EPISODES = [
    ("push", "expert", 0, 45, []),
    ("push", "suboptimal", 1000, 45, ["--modes", "stop"]),
    ("drawer-open", "expert", 0, 60, []),
    ("drawer-open", "suboptimal", 1001, 60, ["--modes", "noise", "--noise_levels", "0.9"]),
]

_tmp = None
_data = {}  # task -> dataset folder


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "reds_metaworld", *args],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=600)


def setUpModule():
    global _tmp
    _tmp = tempfile.mkdtemp(prefix="reds-metaworld-test-")
    for task, policy, seed, steps, extra in EPISODES:
        out = os.path.join(_tmp, task)
        _data[task] = out
        p = _cli("generate", "--task", task, "--episodes", "1", "--policy", policy,
                 "--seed", str(seed), "--out", out, "--max_steps", str(steps), *extra)
        if p.returncode != 0:
            raise AssertionError(f"generate {task} {policy} failed ({p.returncode}):\n{p.stdout}")


def tearDownModule():
    if _tmp:
        shutil.rmtree(_tmp, ignore_errors=True)


def _side(directory):
    with open(os.path.join(directory, "metaworld_episodes.jsonl"), encoding="utf-8") as f:
        return {j["id"]: j for j in (json.loads(line) for line in f)}


def _make_env(name):
    """The paper's set-up, made here from Meta-World directly."""
    env = ALL_V3_ENVIRONMENTS[name](render_mode="rgb_array", camera_name="corner",
                                    width=SIZE, height=SIZE)
    env._partially_observable = False
    env._freeze_rand_vec = False
    env._set_task_called = True
    env.seeded_rand_vec = True
    del env.sawyer_observation_space
    env.model.vis.quality.shadowsize = runner.SHADOW_SIZE
    return env


def _reset(env, seed):
    env.seed(seed)
    env.reset()
    mujoco.mj_forward(env.model, env.data)
    current = env._get_curr_obs_combined_no_goal()
    env._prev_obs = current.copy()
    return np.hstack((current, current, env._get_pos_goal()))


def _label(values, m):
    done = max([i + 1 for i, v in enumerate(values) if v], default=0)
    return min(done, m - 1)


class ReplayTest(unittest.TestCase):
    def _check_episode(self, task, directory, episode_id, side):
        info = dataset.read_episode_info(directory, episode_id)
        name = tasks.find_task(task).name
        steps = side["num_steps"] - 1
        self.assertEqual(info["task"], name)
        self.assertEqual(info["instructions"], INSTRUCTIONS[name])
        self.assertEqual(info["cameras"], ["corner"])
        self.assertEqual((info["height"], info["width"]), (SIZE, SIZE))
        self.assertEqual(info["num_steps"], steps + 1)
        self.assertEqual(len(side["actions"]), steps)
        expert = side["policy"] == "expert"
        self.assertEqual(info["source"], "expert" if expert else "rollout")

        env = _make_env(name)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                obs = _reset(env, side["seed"])
                zero = np.zeros(4, np.float32)
                rewards = [env.evaluate_state(obs, zero)[0]]
                frames = [env.render()[::-1]]
                labels = [_label(CONDITIONS[name](env.compute_reward(zero, obs)), 3)]
                success = []
                for action in side["actions"]:
                    a = np.asarray(action, np.float32)
                    for _ in range(2):  # action repeat 2
                        obs, reward, _, _, step_info = env.step(a)
                    rewards.append(reward)
                    frames.append(env.render()[::-1])
                    labels.append(_label(CONDITIONS[name](env.compute_reward(a, obs)), 3))
                    success.append(bool(step_info["success"]))
        finally:
            env.close()

        for t in range(steps + 1):
            png = np.asarray(Image.open(
                os.path.join(directory, episode_id, "corner", f"{t:06d}.png")).convert("RGB"))
            np.testing.assert_array_equal(png, frames[t], err_msg=f"{episode_id} frame {t}")
        np.testing.assert_array_equal(np.float32(info["dense_reward"]), np.float32(rewards))
        if expert:
            labels = [int(v) for v in np.maximum.accumulate(labels)]
        self.assertEqual(info["labels"], labels)
        self.assertEqual(info["success"], success[-1])
        self.assertEqual(side["solved"], any(success))
        if expert or success[-1]:
            self.assertEqual(info["failed_from"], -1)
        else:
            rises = [t for t in range(1, len(labels)) if labels[t] > labels[t - 1]]
            start = max(side["perturbed_from"], (rises[-1] + 1) if rises else 0)
            self.assertEqual(info["failed_from"], min(start, len(labels) - 1))
        return info, labels

    def test_push(self):
        d = _data["push"]
        ids = dataset.read_manifest(d)
        self.assertEqual(ids, ["ep_000000", "ep_000001"])
        side = _side(d)
        info, labels = self._check_episode("push", d, ids[0], side[ids[0]])
        self.assertTrue(side[ids[0]]["solved"])
        self.assertEqual(labels[0], 0)
        self.assertEqual(labels[-1], 2)  # an expert ends in the holding subtask
        self.assertEqual(sorted(set(labels)), [0, 1, 2])
        rollout = side[ids[1]]
        self.assertEqual(rollout["mode"], "stop")
        self.assertGreaterEqual(rollout["perturbed_from"], 0)
        self._check_episode("push", d, ids[1], rollout)

    def test_drawer_open(self):
        d = _data["drawer-open"]
        ids = dataset.read_manifest(d)
        side = _side(d)
        info, labels = self._check_episode("drawer-open", d, ids[0], side[ids[0]])
        self.assertEqual(labels[-1], 2)
        rollout = side[ids[1]]
        self.assertEqual((rollout["mode"], rollout["noise_level"], rollout["perturbed_from"]),
                         ("noise", 0.9, 0))
        self._check_episode("drawer-open", d, ids[1], rollout)
        self.assertEqual(rollout["versions"]["metaworld"], "3.1.2")

    @unittest.skipUnless(REDS_BIN, "REDS_BIN (the C++ reds tool) is not set")
    def test_cpp_reader_takes_it(self):
        model = os.path.join(_tmp, "models", "push", "1")
        p = subprocess.run(
            [REDS_BIN, "train", "--data", _data["push"] + "," + _data["drawer-open"],
             "--out", model, "--preset", "quick", "--steps", "2", "--batch", "4",
             "--epic_samples", "2", "--canonical_pool", "4", "--embed_dim", "32", "--layers",
             "1", "--heads", "2", "--conv_channels", "8,16", "--log_every", "2",
             "--eval_every", "2", "--threads", "1"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600)
        self.assertEqual(p.returncode, 0, p.stdout[-3000:])
        p = subprocess.run([REDS_BIN, "eval", "--model", model, "--data", _data["push"]],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           timeout=600)
        self.assertEqual(p.returncode, 0, p.stdout[-3000:])


class UnitTest(unittest.TestCase):
    def test_tasks(self):
        self.assertEqual(len(tasks.TASKS), 11)
        for name in ["push", "push-v3", "push_v3", "Peg_Insert_Side"]:
            self.assertIn(tasks.find_task(name).name, ("push-v3", "peg-insert-side-v3"))
        with self.assertRaises(KeyError):
            tasks.find_task("reach")
        subtasks = {s.short_name: s.num_subtasks for s in tasks.TASKS.values()}
        self.assertEqual(subtasks["peg-insert-side"], 4)
        self.assertEqual(subtasks["faucet-close"], 2)
        self.assertEqual(subtasks["lever-pull"], 2)
        self.assertEqual(subtasks["door-close"], 3)
        for spec in tasks.TASKS.values():
            self.assertIn(spec.name, ALL_V3_ENVIRONMENTS)
            self.assertEqual(len(spec.conditions), spec.num_subtasks)

    def test_completed_is_the_furthest_predicate(self):
        self.assertEqual(tasks.completed([False, False]), 0)
        self.assertEqual(tasks.completed([True, False]), 1)
        self.assertEqual(tasks.completed([False, True]), 2)
        self.assertEqual(tasks.completed([True, False, True]), 3)

    def test_failed_from(self):
        self.assertEqual(runner.failed_from([0, 1, 2, 2], True, -1), -1)
        self.assertEqual(runner.failed_from([0, 1, 1, 0, 0], False, -1), 2)
        self.assertEqual(runner.failed_from([0, 1, 1, 0, 0], False, 4), 4)
        self.assertEqual(runner.failed_from([0, 0, 0], False, -1), 0)

    def test_bad_usage(self):
        for args, message in [
                (["--task", "reach"], "unknown task 'reach'"),
                (["--task", "push", "--policy", "suboptimal", "--modes", "nois"],
                 "unknown perturbation mode(s) nois"),
                (["--task", "push", "--policy", "suboptimal", "--noise_levels", "0"],
                 "noise levels must be > 0")]:
            base = ["generate", "--episodes", "1", "--seed", "0", "--out",
                    os.path.join(_tmp, "never")]
            if "--policy" not in args:
                base += ["--policy", "expert"]
            p = _cli(*(base + args))
            self.assertEqual(p.returncode, 2, p.stdout)
            self.assertIn(message, p.stdout)
        self.assertFalse(os.path.exists(os.path.join(_tmp, "never")))
        p = _cli("generate", "--task", "push", "--episodes", "1", "--policy", "expert",
                 "--seed", "0", "--out", os.path.join(_tmp, "never"), "--max_steps", "251")
        self.assertEqual(p.returncode, 2, p.stdout)
        self.assertIn("--max_steps 251 out of range [1, 250]", p.stdout)


if __name__ == "__main__":
    unittest.main()
