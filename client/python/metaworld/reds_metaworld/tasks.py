"""The Meta-World tasks of the REDS paper: subtasks, their code conditions, instructions.

One TaskSpec per task (`TASKS`, by the Meta-World v3 name the installed
metaworld has, e.g. "push-v3"). The conditions are those of the paper's
appendix (../shared/REDS_SPEC.md, "Meta-World: the paper's exact subtask
conditions"), evaluated on the quantities the environment itself computes for
its reward: `compute_reward(action, obs)` returns them as a tuple (the same
call `evaluate_state` makes inside `step`; the v2 reward functions have no side
effects), named here as the environment's own `evaluate_state` names them.

A task has P predicates (the conditions that mark subtasks 1..P done) and m
subtasks: m = P + 1 where the last subtask is the paper's "holding" one (same
condition as the one before: it marks the steps after the goal was reached),
m = P otherwise (Faucet Close, Lever Pull). `completed(...)` counts the
subtasks done now, honestly: the furthest predicate that holds now, since a
later condition (the object at its goal) describes the state the earlier ones
(the gripper at the object) led to; the label of a step is min(completed, m - 1).

Drawer Close is not in the paper's table: it is defined like Drawer Open
(gripper within 0.03 of the handle, then the environment's own success
condition, then holding). Faucet Close's first condition reads
"object_grasped <= 0.9" in the paper, which holds at the start of every
episode; taken here as the paper's words say ("gripper at the faucet handle"):
object_grasped (the environment's reach term, 1 at the handle) >= 0.9.
docs/METAWORLD.md lists both readings.

Pure data and pure functions; thread-safe.
"""

import dataclasses
import math
from typing import Callable, Dict, List, Sequence, Tuple

import numpy as np

# A predicate sees the environment, the observation after the step and the
# named compute_reward quantities of that step.
Predicate = Callable[[object, np.ndarray, Dict[str, float]], bool]


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str                    # Meta-World name, e.g. "push-v3"; the dataset's task
    paper_name: str              # as the paper writes it, e.g. "Push"
    instructions: Tuple[str, ...]
    quantities: Tuple[str, ...]  # names of compute_reward's tuple, in order
    conditions: Tuple[str, ...]  # the predicates as text (docs, errors)
    predicates: Tuple[Predicate, ...]
    holding: bool                # the last subtask is "holding" (m = P + 1)
    # The distance the environment's success condition thresholds (the
    # expert settles while it shrinks: policies.py).
    goal_error: Callable[[object, np.ndarray, Dict[str, float]], float]
    in_paper: bool = True

    @property
    def num_subtasks(self) -> int:
        return len(self.predicates) + (1 if self.holding else 0)

    @property
    def short_name(self) -> str:
        """The name without its version suffix, e.g. "push"."""
        return self.name.rsplit("-v", 1)[0]


def reward_quantities(spec: TaskSpec, env, obs: np.ndarray, action: np.ndarray
                      ) -> Dict[str, float]:
    """compute_reward(action, obs) of the environment, by name.

    Raises RuntimeError when the tuple does not have the length this spec
    names (a Meta-World version whose reward functions differ from the pinned
    one)."""
    values = env.compute_reward(action, obs)
    if len(values) != len(spec.quantities):
        raise RuntimeError(
            f"{spec.name}: compute_reward returned {len(values)} values, expected "
            f"{len(spec.quantities)} ({', '.join(spec.quantities)}): is this the pinned "
            "metaworld (client/python/metaworld/requirements.txt)?")
    return {k: float(v) for k, v in zip(spec.quantities, values)}


def predicate_values(spec: TaskSpec, env, obs: np.ndarray, q: Dict[str, float]) -> List[bool]:
    """Each predicate of `spec` now (P booleans)."""
    return [bool(p(env, obs, q)) for p in spec.predicates]


def completed(values: Sequence[bool]) -> int:
    """Subtasks done now: 1 + the index of the furthest predicate that holds, 0 if none."""
    done = 0
    for i, v in enumerate(values):
        if v:
            done = i + 1
    return done


def label_of(spec: TaskSpec, done: int) -> int:
    """The ongoing subtask when `done` subtasks are done."""
    return min(done, spec.num_subtasks - 1)


_HOLD = "holding (same condition as the one before)"

_SPECS = [
    TaskSpec(
        name="door-open-v3", paper_name="Door Open",
        instructions=("a robot arm grabbing the door handle.",
                      "a robot arm opening a door to the green target point.",
                      "a robot arm holding the door handle near the green target point after "
                      "opening."),
        quantities=("reward", "reward_grab", "reward_ready", "reward_success"),
        conditions=("reward_ready >= 1.0", "abs(obs[4] - _target_pos[0]) <= 0.08", _HOLD),
        predicates=(lambda env, obs, q: q["reward_ready"] >= 1.0,
                    lambda env, obs, q: abs(obs[4] - env._target_pos[0]) <= 0.08),
        goal_error=lambda env, obs, q: abs(obs[4] - env._target_pos[0]),
        holding=True),
    TaskSpec(
        name="drawer-open-v3", paper_name="Drawer Open",
        instructions=("a robot arm grabbing the drawer handle.",
                      "a robot arm opening a drawer to the green target point.",
                      "a robot arm holding the drawer handle near the green target point after "
                      "opening."),
        quantities=("reward", "gripper_error", "gripped", "handle_error", "caging_reward",
                    "opening_reward"),
        conditions=("gripper_error <= 0.03", "handle_error <= 0.03", _HOLD),
        predicates=(lambda env, obs, q: q["gripper_error"] <= 0.03,
                    lambda env, obs, q: q["handle_error"] <= 0.03),
        goal_error=lambda env, obs, q: q["handle_error"],
        holding=True),
    TaskSpec(
        name="push-v3", paper_name="Push",
        instructions=("a robot arm grabbing the red cube.",
                      "a robot arm pushing the grabbed red cube to the green target point.",
                      "a robot arm holding the grabbed red cube near the green target point."),
        quantities=("reward", "tcp_to_obj", "tcp_opened", "target_to_obj", "object_grasped",
                    "in_place"),
        conditions=("tcp_to_obj <= 0.03", "target_to_obj <= 0.05", _HOLD),
        predicates=(lambda env, obs, q: q["tcp_to_obj"] <= 0.03,
                    lambda env, obs, q: q["target_to_obj"] <= 0.05),
        goal_error=lambda env, obs, q: q["target_to_obj"],
        holding=True),
    TaskSpec(
        name="peg-insert-side-v3", paper_name="Peg Insert Side",
        instructions=("a robot arm grabbing the green peg.",
                      "a robot arm lifting the green peg from the floor.",
                      "a robot arm inserting the green peg to the hole of the red box.",
                      "a robot arm holding the green peg after inserting."),
        quantities=("reward", "tcp_to_obj", "tcp_open", "obj_to_target", "grasp_reward",
                    "in_place_reward", "collision_box_front", "ip_orig"),
        conditions=("tcp_to_obj < 0.03 and tcp_open > 0", "obj[2] - 0.1 > obj_init_pos[2]",
                    "obj_to_target <= 0.07", _HOLD),
        predicates=(lambda env, obs, q: q["tcp_to_obj"] < 0.03 and q["tcp_open"] > 0,
                    lambda env, obs, q: obs[6] - 0.1 > env.obj_init_pos[2],
                    lambda env, obs, q: q["obj_to_target"] <= 0.07),
        goal_error=lambda env, obs, q: q["obj_to_target"],
        holding=True),
    TaskSpec(
        name="sweep-into-v3", paper_name="Sweep Into",
        instructions=("a robot arm grabbing the red cube.",
                      "a robot arm sweeping the grabbed red cube to the blue target point.",
                      "a robot arm holding the grabbed red cube near the blue target point."),
        quantities=("reward", "tcp_to_obj", "tcp_opened", "target_to_obj", "object_grasped",
                    "in_place"),
        conditions=("touching_main_object > 0 and tcp_opened > 0", "target_to_obj <= 0.05",
                    _HOLD),
        predicates=(lambda env, obs, q: bool(env.touching_main_object) and q["tcp_opened"] > 0,
                    lambda env, obs, q: q["target_to_obj"] <= 0.05),
        goal_error=lambda env, obs, q: q["target_to_obj"],
        holding=True),
    TaskSpec(
        name="faucet-close-v3", paper_name="Faucet Close",
        instructions=("a robot arm reaching the faucet handle.",
                      "a robot arm rotating the faucet handle to the right."),
        quantities=("reward", "tcp_to_obj", "tcp_opened", "target_to_obj", "object_grasped",
                    "in_place"),
        conditions=("object_grasped >= 0.9 (the paper prints <= 0.9)", "target_to_obj <= 0.07"),
        predicates=(lambda env, obs, q: q["object_grasped"] >= 0.9,
                    lambda env, obs, q: q["target_to_obj"] <= 0.07),
        goal_error=lambda env, obs, q: q["target_to_obj"],
        holding=False),
    TaskSpec(
        name="lever-pull-v3", paper_name="Lever Pull",
        instructions=("a robot arm touching the lever.",
                      "a robot arm pulling up the lever to the red target point."),
        quantities=("reward", "shoulder_to_lever", "ready_to_lift", "lever_error",
                    "lever_engagement"),
        conditions=("ready_to_lift > 0.9", "lever_error <= pi/24"),
        predicates=(lambda env, obs, q: q["ready_to_lift"] > 0.9,
                    lambda env, obs, q: q["lever_error"] <= math.pi / 24),
        goal_error=lambda env, obs, q: q["lever_error"],
        holding=False),
    TaskSpec(
        name="coffee-pull-v3", paper_name="Coffee Pull",
        instructions=("a robot arm grabbing the coffee cup.",
                      "a robot arm moving the coffee cup to the green target point.",
                      "a robot arm holding the cup near the green target point."),
        quantities=("reward", "tcp_to_obj", "tcp_open", "obj_to_target", "grasp_reward",
                    "in_place"),
        conditions=("tcp_to_obj < 0.04 and tcp_open > 0", "obj_to_target <= 0.07", _HOLD),
        predicates=(lambda env, obs, q: q["tcp_to_obj"] < 0.04 and q["tcp_open"] > 0,
                    lambda env, obs, q: q["obj_to_target"] <= 0.07),
        goal_error=lambda env, obs, q: q["obj_to_target"],
        holding=True),
    TaskSpec(
        name="drawer-close-v3", paper_name="Drawer Close",
        instructions=("a robot arm grabbing the drawer handle.",
                      "a robot arm closing a drawer to the green target point.",
                      "a robot arm holding the drawer handle near the green target point after "
                      "closing."),
        quantities=("reward", "tcp_to_obj", "tcp_opened", "target_to_obj", "object_grasped",
                    "in_place"),
        conditions=("|obs[4:7] - obs[0:3]| <= 0.03 (Drawer Open's gripper_error)",
                    "target_to_obj <= TARGET_RADIUS + 0.015 (the environment's success)", _HOLD),
        predicates=(lambda env, obs, q: float(np.linalg.norm(obs[4:7] - obs[0:3])) <= 0.03,
                    lambda env, obs, q: q["target_to_obj"] <= env.TARGET_RADIUS + 0.015),
        goal_error=lambda env, obs, q: q["target_to_obj"],
        holding=True, in_paper=False),
    TaskSpec(
        name="door-close-v3", paper_name="Door Close",
        instructions=("a robot arm grabbing the door handle.",
                      "a robot arm closing a door to the green target point.",
                      "a robot arm holding the door handle near the green target point after "
                      "closing."),
        quantities=("reward", "obj_to_target", "in_place"),
        conditions=("in_place == 1.0", "obj_to_target <= 0.08", _HOLD),
        predicates=(lambda env, obs, q: q["in_place"] == 1.0,
                    lambda env, obs, q: q["obj_to_target"] <= 0.08),
        goal_error=lambda env, obs, q: q["obj_to_target"],
        holding=True),
    TaskSpec(
        name="window-close-v3", paper_name="Window Close",
        instructions=("a robot arm grabbing the window handle.",
                      "a robot arm closing a window from left to right.",
                      "a robot arm holding the window handle after closing the window."),
        quantities=("reward", "tcp_to_obj", "tcp_opened", "target_to_obj", "object_grasped",
                    "in_place"),
        conditions=("tcp_to_obj <= 0.05", "target_to_obj <= 0.05", _HOLD),
        predicates=(lambda env, obs, q: q["tcp_to_obj"] <= 0.05,
                    lambda env, obs, q: q["target_to_obj"] <= 0.05),
        goal_error=lambda env, obs, q: q["target_to_obj"],
        holding=True),
]

TASKS: Dict[str, TaskSpec] = {spec.name: spec for spec in _SPECS}


def find_task(name: str) -> TaskSpec:
    """The spec of `name`: "push-v3", "push" or "push_v3" alike.

    KeyError naming the known tasks otherwise."""
    key = name.strip().lower().replace("_", "-")
    for spec in _SPECS:
        if key in (spec.name, spec.short_name):
            return spec
    raise KeyError(f"unknown task '{name}' (known: "
                   f"{', '.join(s.short_name for s in _SPECS)})")
