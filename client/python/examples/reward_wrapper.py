#!/usr/bin/env python3
"""Adds the REDS reward server's reward and subtask to an environment's transitions.

ReplayEnv stands in for a simulator or a robot: an environment-like class
(reset() -> obs, step(action) -> (obs, done, info)) whose observations are
{camera: (H, W, 3) uint8 RGB frame}. It replays a recorded episode of a
dataset folder (docs/DATASET_FORMAT.md; the PNG frames are read with OpenCV,
python3-opencv), so the example runs without MuJoCo; the action is ignored.
Put your own environment in its place: anything whose observations hold the
model's cameras works.

RewardWrapper opens one Score session for the environment, sends the first
frame of each episode at reset() (it starts the model's window) and every new
frame at step(), and returns Transition(obs, action, reward, next_obs, done,
info): reward is the service's reward for reaching next_obs, info holds the
subtask (index and instruction), normalized and raw reward, the monotonic
cursor's failure flag, the model version, episode_restarted (the session
reopened on another replica) and the environment's own info.

Usage (a server on 127.0.0.1:50051 serving a model "push" trained on the data;
see client/python/README.md):
  reds synth --out /tmp/push --episodes 2 --two_cameras --size 32
  PYTHONPATH=build/client/python /usr/bin/python3 client/python/examples/reward_wrapper.py \\
      --server 127.0.0.1:50051 --model push --episode /tmp/push/ep_000000
Exit codes: 0 ok, 1 RPC error (the gRPC code name and message), 2 bad usage
or an unreadable episode.
"""

import argparse
import collections
import json
import os
import sys
from typing import Any, Dict, Optional, Tuple

import numpy as np

import reds_client

Transition = collections.namedtuple("Transition", "obs action reward next_obs done info")


class ReplayEnv:
    """Replays one recorded episode: reset() gives frame 0, each step() the next.

    info of a step holds the dataset's own subtask label ("label") and, where
    the dataset has one, its hand-engineered dense reward ("dense_reward").
    Frames are read from the PNG files when they are needed.
    """

    def __init__(self, episode_dir: str):
        try:
            import cv2  # python3-opencv
        except ImportError as e:
            raise RuntimeError("ReplayEnv reads PNG frames with OpenCV: install python3-opencv "
                               f"(scripts/install-deps.sh) ({e})") from e
        self._cv2 = cv2
        self.episode_dir = episode_dir
        path = os.path.join(episode_dir, "episode.json")
        try:
            with open(path) as f:
                self.meta = json.load(f)
        except (OSError, ValueError) as e:
            raise RuntimeError(f"cannot read {path}: {e}") from e
        self.cameras = tuple(self.meta["cameras"])
        self.num_steps = int(self.meta["num_steps"])
        self.instructions = tuple(self.meta["instructions"])
        self._t = 0

    def _obs(self, t: int) -> Dict[str, np.ndarray]:
        obs = {}
        for camera in self.cameras:
            path = os.path.join(self.episode_dir, camera, f"{t:06d}.png")
            bgr = self._cv2.imread(path, self._cv2.IMREAD_COLOR)
            if bgr is None:
                raise RuntimeError(f"cannot read frame {path}")
            obs[camera] = self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB)
        return obs

    def _info(self, t: int) -> Dict[str, Any]:
        info = {"t": t, "label": int(self.meta["labels"][t])}
        dense = self.meta.get("dense_reward") or []
        if dense:
            info["dense_reward"] = float(dense[t])
        return info

    def reset(self) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        self._t = 0
        return self._obs(0), self._info(0)

    def step(self, action) -> Tuple[Dict[str, np.ndarray], bool, Dict[str, Any]]:
        if self._t + 1 >= self.num_steps:
            raise RuntimeError("step() after the episode ended: call reset()")
        self._t += 1
        return self._obs(self._t), self._t + 1 >= self.num_steps, self._info(self._t)


class RewardWrapper:
    """Wraps an environment: every transition gets the reward service's reward.

    The keyword arguments go to Client.session() (label, version, task,
    instructions, monotonic, resize, deadline, ...). One session serves every
    episode of the environment (reset() resets it). Not thread-safe.
    """

    def __init__(self, env, client: reds_client.Client, model: str, **session_kwargs):
        self.env = env
        self.session = client.session(model, **session_kwargs)
        self._obs = None
        self._stepped = False

    def _frames(self, obs: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        missing = [c for c in self.session.cameras if c not in obs]
        if missing:
            raise ValueError(f"the model wants cameras {list(self.session.cameras)}; the "
                             f"observation lacks {missing}")
        return {c: obs[c] for c in self.session.cameras}

    @staticmethod
    def _info(result: reds_client.StepResult, env_info: Dict[str, Any]) -> Dict[str, Any]:
        info = dict(env_info)
        info.update(subtask=result.subtask, subtask_instruction=result.subtask_instruction,
                    normalized_reward=result.normalized_reward, raw_reward=result.raw_reward,
                    failed=result.failed, model_version=result.model_version,
                    episode_restarted=result.episode_restarted)
        return info

    def reset(self) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        """Resets the environment and the session; the first frame is scored
        (it starts the window) and its subtask is in the returned info."""
        obs, env_info = self.env.reset()
        if self._stepped:
            self.session.reset()
        result = self.session.step(self._frames(obs))
        self._stepped = True
        self._obs = obs
        return obs, self._info(result, env_info)

    def step(self, action) -> Transition:
        next_obs, done, env_info = self.env.step(action)
        result = self.session.step(self._frames(next_obs))
        transition = Transition(self._obs, action, result.reward, next_obs, done,
                                self._info(result, env_info))
        self._obs = next_obs
        return transition

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> "RewardWrapper":
        return self

    def __exit__(self, exc_type, *rest) -> None:
        if exc_type is None:
            self.close()
        else:
            self.session.cancel()


def _token(args) -> Optional[str]:
    if args.token_file:
        with open(args.token_file) as f:
            return f.read().strip()
    return os.environ.get("REDS_TOKEN") or None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Replay a dataset episode through RewardWrapper and print each transition's "
                    "reward from the REDS reward server.")
    parser.add_argument("--server", default="127.0.0.1:50051",
                        help="host:port, a gRPC target, or replicas a:p,b:p (round robin)")
    parser.add_argument("--model", required=True, help="model name on the server")
    parser.add_argument("--episode", required=True, help="episode folder DATASET/EPISODE_ID")
    parser.add_argument("--label", help="model label, e.g. stable")
    parser.add_argument("--version", type=int, help="model version")
    parser.add_argument("--task", help="a training task of the model (default: its first)")
    parser.add_argument("--monotonic", action="store_true", help="monotonic subtask cursor")
    parser.add_argument("--resize", action="store_true",
                        help="resize frames to the model's frame size on the client")
    parser.add_argument("--token_file", help="access token file (default: $REDS_TOKEN)")
    parser.add_argument("--tls_ca", help="PEM CA of the server's certificate: use TLS")
    parser.add_argument("--deadline", type=float, default=10.0, help="seconds per step")
    args = parser.parse_args(argv)
    if args.label and args.version:
        parser.error("give --label or --version, not both")
    try:
        env = ReplayEnv(args.episode)
        token = _token(args)
    except (RuntimeError, OSError, KeyError) as e:
        print(f"reward_wrapper: {e}", file=sys.stderr)
        return 2

    client = reds_client.Client(args.server, token=token, tls_ca=args.tls_ca)
    rewards, agree = [], 0
    try:
        with RewardWrapper(env, client, args.model, label=args.label, version=args.version,
                           task=args.task, monotonic=args.monotonic, resize=args.resize,
                           deadline=args.deadline) as wrapper:
            obs, info = wrapper.reset()
            print(f"session {wrapper.session.session_id}: model {args.model} version "
                  f"{wrapper.session.model_version}, cameras {','.join(wrapper.session.cameras)}, "
                  f"{len(wrapper.session.instructions)} subtasks")
            print(f"reset   subtask {info['subtask']} ({info['subtask_instruction']})  "
                  f"true {info['label']}")
            done = False
            while not done:
                t = wrapper.step(action=None)
                done = t.done
                rewards.append(t.reward)
                agree += int(t.info["subtask"] == t.info["label"])
                restarted = "  episode restarted" if t.info["episode_restarted"] else ""
                print(f"step {t.info['t']:3d}  reward {t.reward:8.4f}  "
                      f"raw {t.info['raw_reward']:8.4f}  "
                      f"subtask {t.info['subtask']} ({t.info['subtask_instruction']})  "
                      f"true {t.info['label']}  done {t.done}{restarted}")
    except reds_client.RedsError as e:
        print(f"reward_wrapper: {e}", file=sys.stderr)
        return 1
    except (RuntimeError, ValueError) as e:
        print(f"reward_wrapper: {e}", file=sys.stderr)
        return 2
    finally:
        client.close()
    if rewards:
        print(f"{len(rewards)} transitions: mean reward {np.mean(rewards):.4f}, max "
              f"{np.max(rewards):.4f}, subtask = label on {100.0 * agree / len(rewards):.1f} %")
    else:
        print("0 transitions (a one-frame episode)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
