"""Live Meta-World episodes streamed through the reward server, step by step.

The Meta-World counterpart of reds-mujoco-demo (client/tools/mujoco_demo_main.cc):
it opens a Score session on the server (reds_client.Session) for the model,
renders the cameras the model takes at its frame size, runs one episode of
the task's expert or a perturbed rollout (runner.run_episode: the same
episode `generate` writes for that seed, modes, noise levels and length),
and sends each frame to the server as soon as it is rendered, waiting for
the reply before the policy acts on it. It prints a line per step (reward,
inferred and true subtask, latency) and writes into --out:

  reward.png   the reward over the steps, true subtasks shaded, the failure
               phase hatched, the inferred subtask and confidence as strips
               (plot.py, drawn as the project's C++ plots)
  episode.mp4  the first camera scaled up with the reward bar, the reward,
               the inferred and the true subtask drawn on each frame (15 fps;
               episode.gif where OpenCV has no MP4 encoder)
  steps.csv    one row per step, the columns of reds-mujoco-demo's CSV

and a summary: steps, solved or not, failure phase, subtask precision on the
frames before the failure phase, control-loop latency (send -> reply p50,
p99, max), steps per second with simulation and rendering, reopens.

  python -m reds_metaworld live --server 127.0.0.1:50151 --model mw-push --task push \\
      --policy expert --seed 5000 --out live/expert

Exit codes: 0 done, 1 an RPC or simulation error, 2 bad usage (unknown task,
a model whose cameras Meta-World does not have, bad flags).
"""

import csv
import dataclasses
import math
import os
import sys
import time
from typing import List, Optional, Sequence

import numpy as np

from reds_metaworld import policies as pol
from reds_metaworld import runner
from reds_metaworld import tasks as tk

EXIT_RPC = 1
EXIT_USAGE = 2
VIDEO_FPS = 15
CSV_COLUMNS = ("step", "reward", "normalized_reward", "raw_reward", "subtask", "true_subtask",
               "dense_reward", "failed", "in_failure_phase", "latency_ms", "server_us",
               "confidence")


class UsageError(Exception):
    """Bad flags or a model this client cannot feed (exit 2)."""


@dataclasses.dataclass
class LiveStep:
    """One step as the episode went: what was sent and what came back."""
    frame: np.ndarray      # the first camera's frame, RGB (for the video)
    true_subtask: int      # the label the dataset would have (latched for experts)
    dense_reward: float    # Meta-World's reward
    result: object         # reds_client.StepResult
    latency_ms: float      # send -> reply


@dataclasses.dataclass
class LiveEpisode:
    task: str
    policy: str
    seed: int
    mode: str
    model: str
    model_version: int
    cameras: List[str]
    frame_size: int
    instructions: List[str]
    steps: List[LiveStep]
    success: bool
    failed_from: int
    wall_s: float
    reopens: int

    @property
    def subtask_precision(self) -> float:
        """Share of the frames before the failure phase whose inferred subtask
        is the true one (NaN if none)."""
        end = self.failed_from if self.failed_from >= 0 else len(self.steps)
        counted = self.steps[:end]
        if not counted:
            return float("nan")
        return sum(s.result.subtask == s.true_subtask for s in counted) / len(counted)

    def latency_percentile(self, q: float) -> float:
        return _percentile([s.latency_ms for s in self.steps], q)


def _percentile(values: Sequence[float], q: float) -> float:
    """The value at rank ceil(q n) (as reds-mujoco-demo computes it)."""
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(math.ceil(q * len(v))) - 1))]


def run(session, task: str, policy: str, seed: int, *, modes: Sequence[str] = pol.MODES,
        noise_levels: Sequence[float] = pol.DEFAULT_NOISE_LEVELS,
        max_steps: int = runner.MAX_STEPS, on_step=None) -> LiveEpisode:
    """Runs one episode, streaming every frame through `session` (an open
    reds_client.Session) as it is rendered; returns the episode.

    on_step(t, step) is called after each reply. Raises UsageError if the
    model's cameras are not Meta-World's, reds_client.RedsError for an RPC
    failure, RuntimeError if the simulation fails.
    """
    spec = tk.find_task(task)
    try:
        env = runner.MetaWorldEnv(spec.name, cameras=list(session.cameras),
                                  size=session.frame_size)
    except ValueError as e:
        raise UsageError(f"model {session.info.model_name} takes cameras "
                         f"{','.join(session.cameras)} at {session.frame_size} px: {e}") from e
    steps: List[LiveStep] = []
    first = env.cameras[0]

    def stream(t, frames, rec):
        sent = time.monotonic()
        result = session.step(frames)
        latency_ms = (time.monotonic() - sent) * 1000.0
        step = LiveStep(frame=frames[first], true_subtask=rec.labels[t],
                        dense_reward=rec.dense_reward[t], result=result, latency_ms=latency_ms)
        steps.append(step)
        if on_step is not None:
            on_step(t, step)

    start = time.monotonic()
    try:
        rec = runner.run_episode(env, policy, seed, modes=modes, noise_levels=noise_levels,
                                 max_steps=max_steps, on_frame=stream)
    finally:
        env.close()
    return LiveEpisode(task=spec.name, policy=policy, seed=int(seed), mode=rec.mode,
                       model=session.info.model_name, model_version=session.model_version,
                       cameras=list(session.cameras), frame_size=session.frame_size,
                       instructions=list(session.instructions), steps=steps,
                       success=rec.success, failed_from=rec.failed_from,
                       wall_s=time.monotonic() - start, reopens=session.reopen_count)


def _fmt(v: Optional[float], spec: str = ".6f") -> str:
    return "nan" if v is None or not math.isfinite(v) else format(v, spec)


def write_csv(episode: LiveEpisode, path: str) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for t, s in enumerate(episode.steps):
            r = s.result
            in_failure = 0 <= episode.failed_from <= t
            w.writerow([t, _fmt(r.reward), _fmt(r.normalized_reward), _fmt(r.raw_reward),
                        r.subtask, s.true_subtask, _fmt(s.dense_reward), int(r.failed),
                        int(in_failure), f"{s.latency_ms:.3f}", r.server_us,
                        _fmt(r.confidence, ".6g")])


def _title(episode: LiveEpisode) -> str:
    mode = "" if episode.mode in ("expert", episode.policy) else f" ({episode.mode})"
    return (f"{episode.task}, {episode.policy} policy{mode}, seed {episode.seed}: model "
            f"{episode.model} v{episode.model_version} (live)")


def write_plot(episode: LiveEpisode, path: str) -> None:
    from reds_metaworld import plot  # OpenCV: loaded only when drawing
    img = plot.draw_reward_plot(
        [s.result.reward for s in episode.steps], title=_title(episode),
        subtask_names=episode.instructions,
        true_subtask=[s.true_subtask for s in episode.steps],
        inferred_subtask=[s.result.subtask for s in episode.steps],
        failed_from=episode.failed_from,
        confidence=[s.result.confidence for s in episode.steps])
    plot.write_png(img, path)


def video_frame(episode: LiveEpisode, t: int) -> np.ndarray:
    """Step t's video frame: the first camera with the reward bar, the
    reward, the inferred and the true subtask (as reds-mujoco-demo's)."""
    from reds_metaworld import plot
    s = episode.steps[t]
    r = s.result

    def name(k):
        return episode.instructions[k] if 0 <= k < len(episode.instructions) else "?"
    confidence = "-" if r.confidence is None or not math.isfinite(r.confidence) \
        else f"{r.confidence:.2f}"
    lines = [
        (f"step {t}  reward {r.reward:.3f}  confidence {confidence}"
         f"{'  FAILED' if r.failed else ''}", (0, 0, 200) if r.failed else (30, 30, 30)),
        (f"inferred {r.subtask}: {name(r.subtask)}"[:60],
         tuple(0.6 * c for c in plot.band_color(r.subtask))),
        (f"true     {s.true_subtask}: {name(s.true_subtask)}"[:60], (30, 30, 30)),
    ]
    return plot.captioned_frame(s.frame, lines, r.normalized_reward)


def write_video(episode: LiveEpisode, out: str) -> str:
    """Writes out/episode.mp4 (OpenCV, mp4v), or out/episode.gif where
    OpenCV cannot write MP4; returns the path written."""
    import cv2
    frames = [video_frame(episode, t) for t in range(len(episode.steps))]
    path = os.path.join(out, "episode.mp4")
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, (width, height))
    if writer.isOpened():
        for f in frames:
            writer.write(f)
        writer.release()
        if os.path.getsize(path) > 0:
            return path
    from PIL import Image
    path = os.path.join(out, "episode.gif")
    images = [Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:],
                   duration=int(1000 / VIDEO_FPS), loop=0)
    return path


def write_outputs(episode: LiveEpisode, out: str) -> List[str]:
    """reward.png, the video and steps.csv into `out` (created); returns their paths."""
    os.makedirs(out, exist_ok=True)
    paths = [os.path.join(out, "reward.png")]
    write_plot(episode, paths[0])
    paths.append(write_video(episode, out))
    paths.append(os.path.join(out, "steps.csv"))
    write_csv(episode, paths[-1])
    return paths


def summary(episode: LiveEpisode, paths: Sequence[str]) -> str:
    failure = (f", failure phase from step {episode.failed_from}"
               if episode.failed_from >= 0 else "")
    precision = episode.subtask_precision
    precision = ("- (no frame before the failure phase)" if math.isnan(precision)
                 else f"{100.0 * precision:.1f} % (frames before the failure phase)")
    return (f"episode: {len(episode.steps)} steps, "
            f"{'solved' if episode.success else 'not solved'}{failure}; subtask precision "
            f"{precision}\n"
            f"control loop: send -> reply p50 {episode.latency_percentile(0.5):.2f} ms, p99 "
            f"{episode.latency_percentile(0.99):.2f} ms, max "
            f"{episode.latency_percentile(1.0):.2f} ms; "
            f"{len(episode.steps) / episode.wall_s:.1f} steps/s with simulation and rendering; "
            f"{episode.reopens} reopens\n"
            f"wrote {', '.join(paths)}")


def _token(token_file: Optional[str]) -> Optional[str]:
    if token_file:
        with open(token_file, encoding="utf-8") as f:
            return f.read().strip()
    return os.environ.get("REDS_TOKEN") or None


def add_arguments(p) -> None:
    """The flags of `python -m reds_metaworld live`."""
    p.add_argument("--server", default="127.0.0.1:50051",
                   help="host:port, a gRPC target, or replicas a:p,b:p")
    p.add_argument("--model", required=True, help="model name on the server")
    p.add_argument("--version", type=int, help="model version (default: --label or the latest)")
    p.add_argument("--label", help="model version label, e.g. stable")
    p.add_argument("--task", required=True, help="Meta-World task, e.g. push (see `tasks`)")
    p.add_argument("--policy", default="expert", choices=("expert", "suboptimal"))
    p.add_argument("--seed", type=int, default=0,
                   help="episode seed (object and goal placement, perturbation)")
    p.add_argument("--modes", default=",".join(pol.MODES),
                   help="suboptimal: perturbation modes to draw from (as `generate`)")
    p.add_argument("--noise_levels",
                   default=",".join(str(s) for s in pol.DEFAULT_NOISE_LEVELS),
                   help="suboptimal: sigmas the noise mode draws from (as `generate`)")
    p.add_argument("--max_steps", type=int, default=runner.MAX_STEPS,
                   help=f"steps (default and most {runner.MAX_STEPS})")
    p.add_argument("--monotonic", action="store_true",
                   help="the monotonic subtask cursor (failure detection)")
    p.add_argument("--deadline", type=float, default=5.0,
                   help="longest wait for one step's reply, seconds")
    p.add_argument("--out", default="metaworld-live-out",
                   help="output folder: reward.png, episode.mp4, steps.csv")
    p.add_argument("--quiet", action="store_true", help="only the summary, no line per step")
    p.add_argument("--tls_ca", help="PEM CA of the server's certificate: use TLS")
    p.add_argument("--token_file", help="access token file (default: $REDS_TOKEN)")


def main(args) -> int:
    """Runs `live` with parsed flags; returns the exit code."""
    import reds_client

    def usage(message):
        print(f"reds_metaworld live: {message}", file=sys.stderr)
        return EXIT_USAGE
    if args.label and args.version:
        return usage("give --label or --version, not both")
    if args.deadline <= 0:
        return usage("--deadline must be > 0")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    try:
        noise_levels = [float(s) for s in args.noise_levels.split(",") if s.strip()]
        spec = tk.find_task(args.task)
        pol.check_perturbations(modes, noise_levels)
        if not 1 <= args.max_steps <= runner.MAX_STEPS:
            raise ValueError(f"--max_steps {args.max_steps} out of range [1, {runner.MAX_STEPS}]")
        token = _token(args.token_file)
    except (KeyError, ValueError, OSError) as e:
        return usage(e.args[0] if isinstance(e, KeyError) and e.args else e)

    client = reds_client.Client(args.server, token=token, tls_ca=args.tls_ca)
    try:
        session = client.session(args.model, label=args.label, version=args.version,
                                 instructions=list(spec.instructions), monotonic=args.monotonic,
                                 deadline=args.deadline,
                                 routing_key=f"{spec.name}-{args.seed}")
        with session:
            print(f"reds_metaworld live: {spec.name}, {args.policy} policy, seed {args.seed} -> "
                  f"model {session.info.model_name} version {session.model_version} (cameras "
                  f"{','.join(session.cameras)}, {session.frame_size}x{session.frame_size}, "
                  f"session {session.session_id})", flush=True)

            def on_step(t, s):
                if s.result.episode_restarted:
                    print(f"  (the session was reopened at step {t}: the server's window "
                          "history restarted)", flush=True)
                if not args.quiet:
                    print(f"step {t:3d}  reward {s.result.reward:7.3f}  subtask "
                          f"{s.result.subtask} (true {s.true_subtask})"
                          f"{'  FAILED' if s.result.failed else ''}  {s.latency_ms:.1f} ms",
                          flush=True)
            episode = run(session, spec.name, args.policy, args.seed, modes=modes,
                          noise_levels=noise_levels, max_steps=args.max_steps, on_step=on_step)
    except UsageError as e:
        return usage(e)
    except reds_client.RedsError as e:
        print(f"reds_metaworld live: {e}", file=sys.stderr)
        return EXIT_RPC
    except RuntimeError as e:
        print(f"reds_metaworld live: {e}", file=sys.stderr)
        return EXIT_RPC
    finally:
        client.close()
    try:
        paths = write_outputs(episode, args.out)
    except OSError as e:
        print(f"reds_metaworld live: writing {args.out}: {e}", file=sys.stderr)
        return EXIT_RPC
    print(summary(episode, paths))
    return 0
