"""Command line: Meta-World datasets with the REDS paper's subtasks.

  .venv-metaworld/bin/python -m reds_metaworld tasks
  .venv-metaworld/bin/python -m reds_metaworld generate --task push --episodes 50 \\
      --policy expert --seed 0 --out data/mw/push
  .venv-metaworld/bin/python -m reds_metaworld generate --task push --episodes 50 \\
      --policy suboptimal --seed 1000 --out data/mw/push_rollouts \\
      [--modes noise,stop,...] [--noise_levels 0.5,0.75,1.0] \\
      [--cameras corner,corner2] [--size 64] [--max_steps 250]
  .venv-metaworld/bin/python -m reds_metaworld live --server 127.0.0.1:50151 \\
      --model mw-push --task push --policy expert|suboptimal --seed 5000 --out DIR \\
      [--modes ...] [--noise_levels ...] [--max_steps 250] [--monotonic]
      (needs the generated stubs on PYTHONPATH: live.py)

Exit codes: 0 done, 1 a failure while generating (Meta-World missing, the
expert solving too few seeds, a write error) or, for `live`, an RPC or
simulation error, 2 bad usage.
"""

import argparse
import sys

from reds_client.dataset import DatasetError
from reds_metaworld import policies as pol
from reds_metaworld import runner
from reds_metaworld import tasks as tk


def _list(text: str):
    return [part.strip() for part in text.split(",") if part.strip()]


def _floats(text: str):
    try:
        return [float(part) for part in _list(text)]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from e


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m reds_metaworld",
        description="Meta-World datasets with the REDS paper's subtasks (docs/METAWORLD.md).")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("tasks", help="list the tasks, their subtasks, conditions and instructions")
    g = sub.add_parser("generate", help="append episodes of one task to a dataset folder")
    g.add_argument("--task", required=True,
                   help="e.g. push, door-open, peg-insert-side (or the v3 name); see `tasks`")
    g.add_argument("--episodes", type=int, required=True, help="episodes to write")
    g.add_argument("--policy", required=True, choices=("expert", "suboptimal"))
    g.add_argument("--seed", type=int, required=True,
                   help="first seed (experts skip seeds they never solve)")
    g.add_argument("--out", required=True, help="dataset folder (created, or appended to)")
    g.add_argument("--cameras", type=_list, default=list(runner.DEFAULT_CAMERAS),
                   help=f"comma list among {', '.join(runner.CAMERAS)} (default corner)")
    g.add_argument("--size", type=int, default=runner.DEFAULT_SIZE,
                   help="frame size in pixels (default 64)")
    g.add_argument("--modes", type=_list, default=list(pol.MODES),
                   help="suboptimal: perturbation modes to draw from (default all: "
                        f"{','.join(pol.MODES)})")
    g.add_argument("--noise_levels", type=_floats, default=list(pol.DEFAULT_NOISE_LEVELS),
                   help="suboptimal: sigmas the noise mode draws from (default "
                        f"{','.join(str(s) for s in pol.DEFAULT_NOISE_LEVELS)})")
    g.add_argument("--max_steps", type=int, default=runner.MAX_STEPS,
                   help=f"steps per episode at action repeat {runner.ACTION_REPEAT} "
                        f"(default and most {runner.MAX_STEPS})")
    from reds_metaworld import live
    live.add_arguments(sub.add_parser(
        "live", help="stream a live episode through the reward server (reward plot, video, "
                     "CSV)"))
    return parser


def _print_tasks() -> None:
    for spec in tk.TASKS.values():
        note = "" if spec.in_paper else " (not in the paper: defined like Drawer Open)"
        print(f"{spec.short_name} ({spec.name}, {spec.paper_name}){note}")
        for i, text in enumerate(spec.instructions):
            condition = spec.conditions[i] if i < len(spec.conditions) else ""
            print(f"  {i}: {text}    done when: {condition}")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "tasks":
        _print_tasks()
        return 0
    if args.command == "live":
        from reds_metaworld import live
        return live.main(args)
    try:
        tk.find_task(args.task)
        if args.policy == "suboptimal":
            pol.check_perturbations(args.modes, args.noise_levels)
    except (KeyError, ValueError) as e:
        print(f"reds_metaworld: {e.args[0] if e.args else e}", file=sys.stderr)
        return 2
    from reds_metaworld import generate
    try:
        ids = generate.generate(args.task, args.episodes, args.policy, args.seed, args.out,
                                cameras=args.cameras, size=args.size, modes=args.modes,
                                noise_levels=args.noise_levels, max_steps=args.max_steps)
    except ValueError as e:
        print(f"reds_metaworld: {e}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as e:
        print(f"reds_metaworld: {e}", file=sys.stderr)
        return 1
    except DatasetError as e:
        print(f"reds_metaworld: {e}", file=sys.stderr)
        return 1
    print(f"wrote {len(ids)} episodes to {args.out} ({ids[0]} .. {ids[-1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
