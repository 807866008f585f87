"""Experts and perturbed (suboptimal) policies over Meta-World's scripted policies.

Expert: the task's scripted policy (metaworld.policies) until the task is
solved; then it lets the policy go on while that brings the object closer to
its goal (at most SETTLE_STEPS steps), and from there holds still: the hand
stays where it is (its mocap target is pinned to it: the hand lags the mocap,
so a zero action would carry it on by a centimetre or two), the grip stays.
The scripted policies alone do not stop at the goal (a door
swings on past it, a cube is pushed beyond its target), and the paper's last
subtask is the robot holding the goal state.

Suboptimal: the expert perturbed in one mode per episode, drawn from the
episode's seed among the modes asked for (`MODES`):
  noise         Ornstein-Uhlenbeck noise (rho 0.75) on every action, sigma drawn from
                the noise levels asked for (default 0.5, 0.75, 1.0; actions lie in [-1, 1]);
  stop          after 3-20 steps, or 0-5 steps after completing 1..P-1 subtasks,
                stops and idles with the same grip (the hand pinned where it is);
  stop_retreat  as stop, then lifts 8 cm and goes back near its start, fingers open;
  back          after 1..P completed subtasks and 0-11 more steps, retraces its own
                path backwards, then goes back to its start;
  wrong_target  the policy sees the goal shifted by 8-20 cm (policies that read the
                goal: push, peg-insert-side, sweep-into, coffee-pull, door-close), or
                the object shifted by 4-8 cm (the others), from the first step;
  random        random correlated motion and gripper toggles, from the start or after
                the first completed subtask.
perturbed_from is the step the perturbation began (-1 while it has not);
the failure phase of a failed rollout starts there at the earliest.

A policy object is for one episode and one thread.
"""

import dataclasses
from typing import Optional, Sequence

import numpy as np

MODES = ("noise", "stop", "stop_retreat", "back", "wrong_target", "random")
DEFAULT_NOISE_LEVELS = (0.5, 0.75, 1.0)
SETTLE_STEPS = 10


@dataclasses.dataclass
class StepState:
    """What the runner knows about the current step, for the policies."""
    step: int           # index of the current frame (0 = reset)
    completed: int      # subtasks done now (honest)
    success: bool       # the environment's success now
    goal_error: float   # the distance the success condition thresholds
    mocap: np.ndarray   # (3) the hand's mocap target now
    action_scale: float  # metres of mocap motion per unit of action over one step
                         # (all its action repeats)


def check_perturbations(modes: Sequence[str], noise_levels: Sequence[float]) -> None:
    """ValueError unless `modes` is a non-empty list of MODES and every noise level > 0."""
    unknown = [m for m in modes if m not in MODES]
    if not modes or unknown:
        raise ValueError(f"unknown perturbation mode(s) {', '.join(unknown) or '(none given)'} "
                         f"(known: {', '.join(MODES)})")
    if not noise_levels or any(not (float(s) > 0) for s in noise_levels):
        raise ValueError(f"noise levels must be > 0, got {list(noise_levels)!r}")


def _move(hand: np.ndarray, target: np.ndarray, p: float = 10.0) -> np.ndarray:
    return np.clip(p * (target - hand), -1.0, 1.0)


class ExpertPolicy:
    """The scripted policy, settling and holding once the task is solved."""

    mode = "expert"

    def __init__(self, scripted):
        self._scripted = scripted
        self._hold: Optional[np.ndarray] = None  # (hand position, grip)
        self._best_error: Optional[float] = None
        self._solved_steps = 0
        self.perturbed_from = -1

    @property
    def holding(self) -> bool:
        return self._hold is not None

    def act(self, obs: np.ndarray, state: StepState, seen_obs: Optional[np.ndarray] = None
            ) -> np.ndarray:
        """The action for `obs` (the scripted policy reads `seen_obs` if given)."""
        if self._hold is None:
            action = np.clip(np.asarray(
                self._scripted.get_action(obs if seen_obs is None else seen_obs),
                dtype=np.float64), -1.0, 1.0)
            if not state.success:
                return action
            self._solved_steps += 1
            improving = self._best_error is None or state.goal_error < self._best_error - 1e-4
            if improving:
                self._best_error = state.goal_error
            if improving and self._solved_steps <= SETTLE_STEPS:
                return action
            self._hold = np.concatenate([obs[0:3], [action[3]]])
        pin = np.clip((self._hold[0:3] - state.mocap) / state.action_scale, -1.0, 1.0)
        return np.concatenate([pin, [self._hold[3]]])


class _OuNoise:
    def __init__(self, rng: np.random.Generator, sigma: float, rho: float):
        self._rng, self._sigma, self._rho = rng, sigma, rho
        self._value = np.zeros(4)

    def next(self) -> np.ndarray:
        innovation = self._sigma * np.sqrt(1.0 - self._rho ** 2)
        self._value = self._rho * self._value + innovation * self._rng.standard_normal(4)
        return self._value.copy()


class SuboptimalPolicy:
    """The expert perturbed in one mode (see the module docstring)."""

    def __init__(self, scripted, num_predicates: int, reads_goal: bool,
                 rng: np.random.Generator, modes: Sequence[str] = MODES,
                 noise_levels: Sequence[float] = DEFAULT_NOISE_LEVELS):
        """reads_goal: whether the scripted policy reads the goal (obs[-3:]), which
        wrong_target then shifts (otherwise the object, obs[4:7])."""
        check_perturbations(modes, noise_levels)
        self._expert = ExpertPolicy(scripted)
        self._rng = rng
        self.mode = str(modes[int(rng.integers(len(modes)))])
        self.noise_level: Optional[float] = None
        self.perturbed_from = -1
        self._threshold = 0
        self._min_step = 0
        self._wait = 0
        self._waited = 0
        self._start: Optional[np.ndarray] = None
        self._hold_grip = -1.0
        self._last_grip = -1.0
        self._lift_target: Optional[np.ndarray] = None
        self._retreat_target: Optional[np.ndarray] = None
        self._lifted = False
        self._stop_at: Optional[np.ndarray] = None
        self._history = []
        self._replay = -1
        self._shift_goal: Optional[np.ndarray] = None
        self._shift_object: Optional[np.ndarray] = None
        self._random = _OuNoise(rng, 1.0, 0.9)
        self._random_grip = 1.0
        if self.mode == "noise":
            self.noise_level = float(noise_levels[int(rng.integers(len(noise_levels)))])
            self._noise = _OuNoise(rng, self.noise_level, 0.75)
            self.perturbed_from = 0
        elif self.mode in ("stop", "stop_retreat"):
            # From the start (after 3-20 steps) or 0-5 steps after completing
            # 1..P-1 subtasks: before the expert could finish.
            self._threshold = int(rng.integers(num_predicates))        # 0 .. P-1
            self._wait = int(rng.integers(3, 21)) if self._threshold == 0 else int(
                rng.integers(0, 6))
        elif self.mode == "back":
            self._threshold = 1 + int(rng.integers(num_predicates))    # 1 .. P
            self._wait = int(rng.integers(0, 12))
        elif self.mode == "wrong_target":
            angle = rng.uniform(0, 2 * np.pi)
            direction = np.array([np.cos(angle), np.sin(angle), 0.0])
            if reads_goal:
                self._shift_goal = direction * rng.uniform(0.08, 0.20)
            else:
                self._shift_object = direction * rng.uniform(0.04, 0.08)
            self.perturbed_from = 0
        elif self.mode == "random":
            self._threshold = int(rng.integers(2))                     # 0 or 1
            self._min_step = 0 if self._threshold == 0 else 1

    def _expert_action(self, obs: np.ndarray, state: StepState) -> np.ndarray:
        seen = None
        if self._shift_goal is not None or self._shift_object is not None:
            seen = obs.copy()
            if self._shift_goal is not None:
                seen[-3:] += self._shift_goal
            if self._shift_object is not None:
                seen[4:7] += self._shift_object
        return self._expert.act(obs, state, seen)

    def act(self, obs: np.ndarray, state: StepState) -> np.ndarray:
        hand = obs[0:3]
        if state.step == 0:
            self._start = hand.copy()
        if self.mode == "noise":
            return np.clip(self._expert_action(obs, state) + self._noise.next(), -1.0, 1.0)
        if self.mode == "wrong_target":
            return self._expert_action(obs, state)
        if self.mode in ("stop", "stop_retreat"):
            if self.perturbed_from < 0 and state.completed >= self._threshold:
                self._waited += 1
            if self.perturbed_from < 0 and self._waited > self._wait:
                self.perturbed_from = state.step
                self._lift_target = np.array([hand[0], hand[1], max(hand[2] + 0.08, 0.15)])
                self._retreat_target = self._start + np.array(
                    [self._rng.uniform(-0.1, 0.1), self._rng.uniform(-0.05, 0.05), 0.0])
            if self.perturbed_from < 0:
                a = self._expert_action(obs, state)
                self._last_grip = float(a[3])
                return a
            if self.mode == "stop":
                if self._stop_at is None:
                    self._stop_at = hand.copy()
                pin = np.clip((self._stop_at - state.mocap) / state.action_scale, -1.0, 1.0)
                return np.concatenate([pin, [self._last_grip]])
            if not self._lifted and np.linalg.norm(hand - self._lift_target) < 0.01:
                self._lifted = True
            target = self._retreat_target if self._lifted else self._lift_target
            return np.concatenate([_move(hand, target), [-1.0]])
        if self.mode == "back":
            if self.perturbed_from < 0:
                if state.completed >= self._threshold:
                    self._waited += 1
                if self._waited > self._wait:
                    self.perturbed_from = state.step
                    self._replay = len(self._history) - 1
                else:
                    a = self._expert_action(obs, state)
                    self._history.append((hand.copy(), float(a[3])))
                    return a
            if self._replay < 0:
                return np.concatenate([_move(hand, self._start), [-1.0]])
            target, grip = self._history[self._replay]
            self._replay -= 1
            return np.concatenate([_move(hand, target), [grip]])
        # random
        if (self.perturbed_from < 0 and state.completed >= self._threshold
                and state.step >= self._min_step):
            self.perturbed_from = state.step
        if self.perturbed_from < 0:
            return self._expert_action(obs, state)
        a = self._random.next()
        if self._rng.uniform() < 0.08:
            self._random_grip = -self._random_grip
        a[3] = self._random_grip
        return np.clip(a, -1.0, 1.0)
