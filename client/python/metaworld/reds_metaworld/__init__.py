"""reds_metaworld: Meta-World datasets with the REDS paper's subtasks (docs/METAWORLD.md).

Start here. The command line (`python -m reds_metaworld generate ...`, in
__main__.py) writes datasets of docs/DATASET_FORMAT.md through
reds_client.dataset, the Python client's one dataset writer. The modules:

  tasks.py     the paper's tasks: subtasks, code conditions, instructions (pure data)
  policies.py  experts over Meta-World's scripted policies and their perturbations
  runner.py    MetaWorldEnv (rendering as the paper: corner camera, 64 x 64, action
               repeat 2, <= 250 steps) and run_episode -> EpisodeRecord
  generate.py  episodes into a dataset folder, with progress and the side file
               metaworld_episodes.jsonl (seed, mode, noise level per episode)
  live.py      live episodes streamed through the reward server frame by frame
               (reds_client.Session): reward plot, video, per-step CSV, latency
  plot.py      the reward plot and captioned video frames, drawn as model/plot.cc

Runs in the project's Meta-World environment (scripts/install-deps.sh
--metaworld: .venv-metaworld, pinned versions in requirements.txt).
"""

__all__ = ["tasks", "policies", "runner", "generate", "live", "plot"]
