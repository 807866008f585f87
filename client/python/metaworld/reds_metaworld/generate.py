"""Writes Meta-World episodes into a dataset folder (docs/DATASET_FORMAT.md).

generate() appends N episodes of one task and one policy through
reds_client.dataset.DatasetWriter (the folder may already hold episodes; one
writer per folder at a time). Experts run seeds seed, seed + 1, ... and an
expert that never solves the task is not written: the next seed is tried, up
to 3 N seeds (then RuntimeError). Suboptimal rollouts run seeds seed ..
seed + N - 1, all written.

Beside the format's files, each written episode gets one line in
DIR/metaworld_episodes.jsonl (readers of the format ignore other files):
{"id", "task", "policy", "mode", "noise_level", "seed", "perturbed_from",
"success", "solved", "failed_from", "num_steps", "cameras", "size",
"versions", "actions"}: what a split needs to know (e.g. which perturbation
modes a test set used), and the policy's actions ((num_steps - 1) x 4, as the
float32 values the environment got), which replay the episode exactly from
its seed.
"""

import importlib.metadata
import json
import os
import sys
import time
from typing import Callable, List, Optional, Sequence

from reds_client import dataset
from reds_metaworld import policies as pol
from reds_metaworld import runner

SIDE_FILE = "metaworld_episodes.jsonl"
MAX_EXPERT_SEED_FACTOR = 3


def versions() -> dict:
    """The versions of the packages that shape the data."""
    out = {}
    for package in ("metaworld", "mujoco", "gymnasium", "numpy"):
        try:
            out[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            out[package] = None
    return out


def _append_line(path: str, record: dict) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _format_seconds(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds >= 3600:
        return f"{seconds // 3600}h{(seconds % 3600) // 60:02d}m"
    if seconds >= 60:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds}s"


def generate(task: str, episodes: int, policy: str, seed: int, out: str, *,
             cameras: Sequence[str] = runner.DEFAULT_CAMERAS, size: int = runner.DEFAULT_SIZE,
             modes: Sequence[str] = pol.MODES,
             noise_levels: Sequence[float] = pol.DEFAULT_NOISE_LEVELS,
             max_steps: int = runner.MAX_STEPS,
             progress: Optional[Callable[[str], None]] = None) -> List[str]:
    """Writes `episodes` episodes into `out`; returns their ids.

    progress (default: a line per episode on stderr) gets one line per
    episode: done/N, id, seed, mode, success so far, episodes per second, ETA.
    """
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if policy not in ("expert", "suboptimal"):
        raise ValueError(f"unknown policy '{policy}' (known: expert, suboptimal)")
    if policy == "suboptimal":
        pol.check_perturbations(modes, noise_levels)
    if progress is None:
        def progress(line):
            print(line, file=sys.stderr, flush=True)
    env = runner.MetaWorldEnv(task, cameras=cameras, size=size)
    try:
        limit = env.env.max_path_length // runner.ACTION_REPEAT
        if max_steps < 1 or max_steps > limit:
            raise ValueError(f"--max_steps {max_steps} out of range [1, {limit}]")
        writer = dataset.DatasetWriter(out)
        side = os.path.join(out, SIDE_FILE)
        ids: List[str] = []
        skipped: List[int] = []
        successes = 0
        start = time.monotonic()
        next_seed = seed
        last_seed = seed + (MAX_EXPERT_SEED_FACTOR * episodes if policy == "expert"
                            else episodes) - 1
        while len(ids) < episodes:
            if next_seed > last_seed:
                raise RuntimeError(
                    f"{env.spec.name}: the expert solved only {len(ids)} of "
                    f"{next_seed - seed} seeds from {seed} (skipped {skipped}); "
                    f"{len(ids)} episodes were written to {out}")
            episode_seed = next_seed
            next_seed += 1
            rec = runner.run_episode(env, policy, episode_seed, modes=modes,
                                     noise_levels=noise_levels, max_steps=max_steps)
            if policy == "expert" and not rec.solved:
                skipped.append(episode_seed)
                progress(f"{env.spec.name} expert seed {episode_seed}: never solved, skipped")
                continue
            episode_id = writer.add(rec.episode_info(), rec.frames)
            _append_line(side, {
                "id": episode_id, "task": rec.task, "policy": rec.policy, "mode": rec.mode,
                "noise_level": rec.noise_level, "seed": rec.seed,
                "perturbed_from": rec.perturbed_from, "success": rec.success,
                "solved": rec.solved, "failed_from": rec.failed_from,
                "num_steps": rec.num_steps, "cameras": list(env.cameras), "size": env.size,
                "versions": versions(),
                "actions": [[dataset.shortest_float32(a) for a in action]
                            for action in rec.actions]})
            ids.append(episode_id)
            successes += int(rec.success)
            elapsed = time.monotonic() - start
            rate = len(ids) / elapsed if elapsed > 0 else 0.0
            eta = (episodes - len(ids)) / rate if rate > 0 else 0.0
            progress(f"{env.spec.name} {policy} {len(ids)}/{episodes} {episode_id} seed "
                     f"{episode_seed} {rec.mode} success {successes}/{len(ids)} "
                     f"{rate * 60:.1f} episodes/min ETA {_format_seconds(eta)}")
        if skipped:
            progress(f"{env.spec.name}: {len(skipped)} expert seed(s) never solved the task "
                     f"and were skipped: {skipped}")
        return ids
    finally:
        env.close()
