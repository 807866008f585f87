"""Runs and records Meta-World episodes as the paper does.

The paper's setting: the fixed "corner" camera, 64 x 64 frames, action repeat 2
(one policy action, two environment steps, one frame), at most 250 steps
(Meta-World's 500-step limit at repeat 2). An episode of S steps has S + 1
frames: the reset frame and one per step; entry t of the labels and of the
dense reward belongs to frame t.

- Frames: `env.render()` of each camera with its rows reversed. Meta-World's
  cameras were set up for mujoco_py, which returned images bottom row first;
  through gymnasium's renderer the corner camera is upside down, and reversing
  the rows gives the image the paper's agents saw. The shadow map is
  SHADOW_SIZE (Meta-World's 4096 costs 2-4x the frame time under llvmpipe and
  changes a 64 x 64 frame by less than 1 level in mean).
- Dense reward: the reward `env.step` returns for the step that ends on frame
  t (the second of the two repeats: the reward of the state frame t shows);
  for the reset frame `env.evaluate_state(obs, zero action)`.
- Labels (tasks.py for the conditions): experts latch, labels[t] =
  max over t' <= t of min(completed(t'), m - 1), never decreasing; rollouts
  keep the honest min(completed(t), m - 1).
- success: the environment's info["success"] at the last frame (as the MuJoCo
  suite); `solved`: at any frame (Meta-World's own measure of its scripted
  policies). Some objects do not stay at their goal (Lever Pull's lever swings
  past its target range, a swept cube drifts in the hole), so an expert may
  have solved the task and not end solved.
- failed_from: -1 for experts (demonstrations: latched labels, no failure
  phase) and for rollouts that end solved; otherwise the first step after the
  last rise of the labels, and not before the perturbation began (as the
  MuJoCo suite, sim/policy.cc SimFailedFrom).

MUJOCO_GL picks the OpenGL back end; this module sets it to "egl" when it is
unset, before MuJoCo loads (headless Mesa; "osmesa" also works, slower).
A MetaWorldEnv is for one thread.
"""

import dataclasses
import os
import warnings
from typing import Callable, Dict, List, Optional, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from reds_metaworld import policies as pol  # noqa: E402
from reds_metaworld import tasks as tk  # noqa: E402

CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
DEFAULT_CAMERAS = ("corner",)
DEFAULT_SIZE = 64
ACTION_REPEAT = 2
MAX_STEPS = 250
SHADOW_SIZE = 1024


def _metaworld():
    try:
        import metaworld  # noqa: F401
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
        from metaworld.policies import ENV_POLICY_MAP
    except ImportError as e:
        raise RuntimeError(
            "Meta-World is not installed for this Python: run scripts/install-deps.sh "
            "--metaworld and use .venv-metaworld/bin/python "
            f"(client/python/metaworld/README.md) ({e})") from e
    return ALL_V3_ENVIRONMENTS, ENV_POLICY_MAP


class MetaWorldEnv:
    """One Meta-World task with the paper's rendering; reused over episodes.

    reset(seed) places the objects as Meta-World's own random reset does, from
    a generator seeded with `seed` (the same seed gives the same episode start).
    """

    def __init__(self, task: str, cameras: Sequence[str] = DEFAULT_CAMERAS,
                 size: int = DEFAULT_SIZE, render: bool = True):
        self.spec = tk.find_task(task)
        if not cameras:
            raise ValueError("no cameras")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown camera(s) {', '.join(unknown)} (Meta-World's: "
                             f"{', '.join(CAMERAS)})")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"a camera is named twice in {list(cameras)}")
        if size < 8 or size > 1024:
            raise ValueError(f"frame size {size} out of range [8, 1024]")
        self.cameras = list(cameras)
        self.size = int(size)
        envs, policies = _metaworld()
        if self.spec.name not in envs:
            raise RuntimeError(f"the installed metaworld has no '{self.spec.name}' "
                               "(see client/python/metaworld/requirements.txt)")
        self._render = render
        kwargs = {}
        if render:
            kwargs = dict(render_mode="rgb_array", camera_name=self.cameras[0],
                          width=self.size, height=self.size)
        env = envs[self.spec.name](**kwargs)
        # Meta-World's "goal observable" set-up, seeded from our generator.
        env._partially_observable = False
        env._freeze_rand_vec = False
        env._set_task_called = True
        env.seeded_rand_vec = True
        del env.sawyer_observation_space  # a cached property of _partially_observable
        env.model.vis.quality.shadowsize = SHADOW_SIZE
        self.env = env
        self._camera_ids = []
        if render:
            import mujoco
            for cam in self.cameras:
                cam_id = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
                if cam_id < 0:
                    raise ValueError(f"{self.spec.name} has no camera '{cam}'")
                self._camera_ids.append(cam_id)
        self._scripted_class = policies[self.spec.name]
        self.policy_reads_goal = _reads_goal(self._scripted_class)

    def scripted_policy(self):
        """A fresh instance of the task's scripted policy."""
        return self._scripted_class()

    def reset(self, seed: int) -> np.ndarray:
        """Meta-World's reset, then the kinematics brought up to date.

        Several tasks move bodies or joints in reset_model without recomputing
        the kinematics (window-close sets its slide joint, drawer-open moves
        the drawer body), so the observation and the frame of the reset would
        show the previous episode's object; mj_forward and a fresh observation
        (current state twice, as Meta-World's reset stacks it) fix both."""
        import mujoco
        self.env.seed(int(seed))
        self.env.reset()
        mujoco.mj_forward(self.env.model, self.env.data)
        current = self.env._get_curr_obs_combined_no_goal()
        self.env._prev_obs = current.copy()
        return np.hstack((current, current, self.env._get_pos_goal())).astype(np.float64)

    def step(self, action: np.ndarray):
        """ACTION_REPEAT environment steps with `action`; (obs, reward, info) of the last."""
        action = np.asarray(action, dtype=np.float32)
        for _ in range(ACTION_REPEAT):
            obs, reward, _, _, info = self.env.step(action)
            if self.env._did_see_sim_exception:
                raise RuntimeError(f"{self.spec.name}: the simulation became unstable")
        return obs, float(reward), info

    def render(self) -> Dict[str, np.ndarray]:
        """One (size, size, 3) uint8 RGB frame per camera, rows reversed (see above)."""
        if not self._render:
            raise RuntimeError("this MetaWorldEnv was made with render=False")
        renderer = self.env.mujoco_renderer
        frames = {}
        for cam, cam_id in zip(self.cameras, self._camera_ids):
            renderer.camera_id = cam_id
            frames[cam] = np.ascontiguousarray(self.env.render()[::-1])
        renderer.camera_id = self._camera_ids[0]
        return frames

    def close(self) -> None:
        self.env.close()


def _reads_goal(policy_class) -> bool:
    """Whether a scripted policy parses the goal position (obs[36:39]) into a
    field it uses (Meta-World names the ones it ignores "unused...")."""
    fields = policy_class._parse_obs(np.arange(39, dtype=np.float64))
    for name, value in fields.items():
        if name.startswith("unused") or name == "_prev_obs":
            continue
        if {36, 37, 38} & set(int(v) for v in np.atleast_1d(value)):
            return True
    return False


@dataclasses.dataclass
class EpisodeRecord:
    """One recorded episode (T = steps + 1 frames)."""
    task: str
    seed: int
    policy: str                    # "expert" or "suboptimal"
    mode: str                      # "expert" or the perturbation mode
    noise_level: Optional[float]
    perturbed_from: int
    instructions: List[str]
    cameras: List[str]
    frames: Dict[str, np.ndarray]  # camera -> (T, H, W, 3) uint8 RGB
    labels: List[int]              # (T) as written: latched (experts) or honest
    honest_labels: List[int]       # (T) min(completed, m - 1)
    completed: List[int]           # (T) subtasks done now
    predicates: List[List[bool]]   # (T, P)
    dense_reward: List[float]      # (T) Meta-World's reward
    env_success: List[bool]        # (T) info["success"]
    actions: List[List[float]]     # (T - 1, 4) the actions the environment got (float32)
    success: bool                  # solved at the last frame
    solved: bool                   # solved at some frame
    failed_from: int

    @property
    def num_steps(self) -> int:
        return len(self.labels)

    def episode_info(self):
        """The dataset's EpisodeInfo (reds_client.dataset) of this episode."""
        from reds_client import dataset
        return dataset.EpisodeInfo(
            task=self.task, instructions=list(self.instructions), cameras=list(self.cameras),
            labels=list(self.labels), success=bool(self.success),
            source="expert" if self.policy == "expert" else "rollout",
            failed_from=self.failed_from, dense_reward=list(self.dense_reward))


def failed_from(labels: Sequence[int], success: bool, perturbed_from: int) -> int:
    """The first failed step (sim/policy.cc SimFailedFrom): -1 for a success."""
    if success or not labels:
        return -1
    last_increase = -1
    for t in range(1, len(labels)):
        if labels[t] > labels[t - 1]:
            last_increase = t
    return int(min(max(perturbed_from, last_increase + 1, 0), len(labels) - 1))


def run_episode(env: MetaWorldEnv, policy: str, seed: int, *,
                modes: Sequence[str] = pol.MODES,
                noise_levels: Sequence[float] = pol.DEFAULT_NOISE_LEVELS,
                max_steps: int = MAX_STEPS,
                on_frame: Optional[Callable[[int, Dict[str, np.ndarray], "EpisodeRecord"],
                                            None]] = None) -> EpisodeRecord:
    """Runs one episode of `policy` ("expert" or "suboptimal") from `seed`.

    on_frame(t, frames, rec), if given, is called once per rendered frame as the
    episode goes, before the policy acts on it: t is the frame's index,
    frames its {camera: (H, W, 3) uint8 RGB} render, rec the record so far
    (rec.labels[t] and rec.dense_reward[t] are the frame's; rec.frames is
    filled at the end). The live client (live.py) streams the frame to the
    reward server there. An exception it raises ends the episode.
    """
    spec = env.spec
    if policy not in ("expert", "suboptimal"):
        raise ValueError(f"unknown policy '{policy}' (known: expert, suboptimal)")
    limit = env.env.max_path_length // ACTION_REPEAT
    if max_steps < 1 or max_steps > limit:
        raise ValueError(f"max_steps {max_steps} out of range [1, {limit}] (Meta-World's "
                         f"{env.env.max_path_length}-step limit at action repeat {ACTION_REPEAT})")
    scripted = env.scripted_policy()
    if policy == "expert":
        actor = pol.ExpertPolicy(scripted)
    else:
        rng = np.random.default_rng([int(seed), _task_salt(spec.name)])
        actor = pol.SuboptimalPolicy(scripted, len(spec.predicates), env.policy_reads_goal, rng,
                                     modes=modes, noise_levels=noise_levels)
    m = spec.num_subtasks
    rec = EpisodeRecord(task=spec.name, seed=int(seed), policy=policy, mode=actor.mode,
                        noise_level=getattr(actor, "noise_level", None), perturbed_from=-1,
                        instructions=list(spec.instructions), cameras=list(env.cameras),
                        frames={}, labels=[], honest_labels=[], completed=[], predicates=[],
                        dense_reward=[], env_success=[], actions=[], success=False,
                        solved=False, failed_from=-1)
    frames: Dict[str, List[np.ndarray]] = {c: [] for c in env.cameras}
    latched = 0

    def record(obs, action, reward, success):
        nonlocal latched
        q = tk.reward_quantities(spec, env.env, obs, action)
        values = tk.predicate_values(spec, env.env, obs, q)
        done = tk.completed(values)
        honest = tk.label_of(spec, done)
        latched = max(latched, honest)
        rec.predicates.append(values)
        rec.completed.append(done)
        rec.honest_labels.append(honest)
        rec.labels.append(latched if policy == "expert" else honest)
        rec.dense_reward.append(float(reward))
        rec.env_success.append(bool(success))
        if env._render:
            rendered = env.render()
            for cam, frame in rendered.items():
                frames[cam].append(frame)
            if on_frame is not None:
                on_frame(len(rec.labels) - 1, rendered, rec)
        return pol.StepState(step=len(rec.labels) - 1, completed=done, success=bool(success),
                             goal_error=float(spec.goal_error(env.env, obs, q)),
                             mocap=env.env.data.mocap_pos[0].copy(),
                             action_scale=float(env.env.action_scale) * ACTION_REPEAT)

    with warnings.catch_warnings():
        # The scripted policies warn on every saturated action.
        warnings.simplefilter("ignore", UserWarning)
        obs = env.reset(seed)
        zero = np.zeros(4, dtype=np.float32)
        reward0, info0 = env.env.evaluate_state(obs, zero)
        state = record(obs, zero, reward0, info0["success"] > 0)
        for _ in range(max_steps):
            action = np.asarray(actor.act(obs, state), dtype=np.float32)
            rec.actions.append([float(a) for a in action])
            obs, reward, info = env.step(action)
            state = record(obs, action, reward, info["success"] > 0)
    rec.frames = {c: np.stack(f) for c, f in frames.items()} if env._render else {}
    rec.perturbed_from = actor.perturbed_from
    rec.success = rec.env_success[-1]
    rec.solved = any(rec.env_success)
    rec.failed_from = (-1 if policy == "expert"
                       else failed_from(rec.labels, rec.success, rec.perturbed_from))
    return rec


def _task_salt(name: str) -> int:
    """Different tasks draw different perturbations for the same seed."""
    import zlib
    return zlib.crc32(name.encode("utf-8"))
