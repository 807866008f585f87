"""Tests of client/python/examples/reward_wrapper.py against a real reds-server:
the RewardWrapper API on a replayed dataset episode and the command line.
Run by CTest as python_client_example (client/python/CMakeLists.txt).
"""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import reds_client
import server_fixture as fx

_EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "..", "..", "client", "python", "examples",
                        "reward_wrapper.py")
_tmp = None
_model = None
_server = None


def _load_example():
    spec = importlib.util.spec_from_file_location("reward_wrapper", _EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


example = _load_example()


def setUpModule():
    global _tmp, _model, _server
    _tmp = tempfile.mkdtemp(prefix="reds-python-example-")
    _model = fx.make_model(_tmp)
    _server = fx.start_servers(_model["repository"], _tmp, {"main": []})["main"]


def tearDownModule():
    if _server is not None:
        _server.stop()
    if _tmp is not None:
        shutil.rmtree(_tmp, ignore_errors=True)


class RewardWrapperTest(unittest.TestCase):
    def setUp(self):
        self.episode = os.path.join(_model["data"], "ep_000000")
        with open(os.path.join(self.episode, "episode.json")) as f:
            self.meta = json.load(f)
        self.client = reds_client.Client(_server.address, deadline=20)
        self.addCleanup(self.client.close)

    def run_episode(self, wrapper):
        obs, info = wrapper.reset()
        transitions, done = [], False
        while not done:
            t = wrapper.step(action=None)
            transitions.append(t)
            done = t.done
        return obs, info, transitions

    def test_transitions_carry_the_service_reward_and_subtask(self):
        env = example.ReplayEnv(self.episode)
        self.assertEqual(env.cameras, fx.CAMERAS)
        with example.RewardWrapper(env, self.client, fx.MODEL) as wrapper:
            obs0, info0, transitions = self.run_episode(wrapper)
            self.assertEqual(len(transitions), self.meta["num_steps"] - 1)
            self.assertEqual([t.done for t in transitions],
                             [False] * (len(transitions) - 1) + [True])
            self.assertEqual(sorted(obs0), list(fx.CAMERAS))
            self.assertEqual(obs0["front"].shape, (fx.FRAME_SIZE, fx.FRAME_SIZE, 3))
            self.assertIn(info0["subtask"], range(3))
            # Each transition's obs is the previous one's next_obs.
            self.assertIs(transitions[0].obs, obs0)
            for a, b in zip(transitions, transitions[1:]):
                self.assertIs(b.obs, a.next_obs)
            for step, t in enumerate(transitions, start=1):
                self.assertEqual(t.info["t"], step)
                self.assertEqual(t.info["label"], self.meta["labels"][step])
                self.assertEqual(t.info["subtask_instruction"],
                                 wrapper.session.instructions[t.info["subtask"]])
                self.assertEqual(t.reward, t.info["normalized_reward"])
                self.assertFalse(t.info["episode_restarted"])

            # The rewards are the service's: frame t's score of the whole episode.
            frames = [obs0] + [t.next_obs for t in transitions]
            want = self.client.score_episode(fx.MODEL, frames)
            self.assertEqual(want[0].subtask, info0["subtask"])
            for t, w in zip(transitions, want[1:]):
                self.assertAlmostEqual(t.reward, w.reward, delta=1e-5)
                self.assertEqual(t.info["subtask"], w.subtask)

            # A second episode resets the session: the same rewards again.
            _, _, again = self.run_episode(wrapper)
            for a, b in zip(again, transitions):
                self.assertAlmostEqual(a.reward, b.reward, delta=1e-5)

    def test_an_observation_without_the_model_cameras_is_refused(self):
        class FrontOnly(example.ReplayEnv):
            def _obs(self, t):
                return {"front": super()._obs(t)["front"]}

        with example.RewardWrapper(FrontOnly(self.episode), self.client, fx.MODEL) as wrapper:
            with self.assertRaisesRegex(ValueError, "lacks \\['wrist'\\]"):
                wrapper.reset()

    def run_cli(self, *args):
        env = dict(os.environ)
        return subprocess.run([sys.executable, _EXAMPLE, "--server", _server.address, *args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, timeout=60,
                              text=True)

    def test_command_line_prints_every_transition(self):
        run = self.run_cli("--model", fx.MODEL, "--episode", self.episode, "--monotonic")
        self.assertEqual(run.returncode, 0, run.stderr)
        steps = [line for line in run.stdout.splitlines() if line.startswith("step ")]
        self.assertEqual(len(steps), self.meta["num_steps"] - 1, run.stdout)
        self.assertIn("reward", steps[0])
        self.assertIn("done True", steps[-1])
        self.assertIn(f"{self.meta['num_steps'] - 1} transitions: mean reward", run.stdout)

    def test_command_line_exit_codes(self):
        run = self.run_cli("--model", "nope", "--episode", self.episode)
        self.assertEqual(run.returncode, 1, run.stdout + run.stderr)
        self.assertIn("NOT_FOUND", run.stderr)
        run = self.run_cli("--model", fx.MODEL, "--episode", os.path.join(_tmp, "no_episode"))
        self.assertEqual(run.returncode, 2, run.stdout + run.stderr)
        self.assertIn("episode.json", run.stderr)


if __name__ == "__main__":
    unittest.main()
