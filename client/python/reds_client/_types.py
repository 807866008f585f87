"""The error class and the plain result objects of the Python client.

Results are frozen dataclasses built from the generated messages, so user code
never needs the protobuf types. Immutable, hence safe to share between threads.
"""

import dataclasses
import json
from typing import Dict, Optional, Tuple

import grpc

# grpc.StatusCode by its integer value (StreamError.code is an int).
_CODES_BY_VALUE = {code.value[0]: code for code in grpc.StatusCode}


def status_code(value: int) -> grpc.StatusCode:
    """The grpc.StatusCode of an integer code (UNKNOWN for values gRPC lacks)."""
    return _CODES_BY_VALUE.get(int(value), grpc.StatusCode.UNKNOWN)


class RedsError(Exception):
    """Every failure of the client: an RPC status, an in-stream error or bad input.

    Attributes:
      code: a grpc.StatusCode, e.g. grpc.StatusCode.NOT_FOUND for an unknown
        model or INVALID_ARGUMENT for a frame of the wrong size.
      message: what was wrong (the server's message, or the client's own for
        input it refuses before sending).
      step_index: the step an error refers to (stream steps), else None.
      retry_after: for a stream step refused for load (RESOURCE_EXHAUSTED),
        the server's estimate in seconds of when the same step would be
        admitted (wait that long before sending it again); else None.

    str(error) is "CODE: message", like reds-client prints it.
    """

    def __init__(self, code: grpc.StatusCode, message: str, step_index: Optional[int] = None,
                 retry_after: Optional[float] = None):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message
        self.step_index = step_index
        self.retry_after = retry_after

    @classmethod
    def from_rpc_error(cls, error: grpc.RpcError) -> "RedsError":
        """The RedsError of a failed gRPC call."""
        code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
        details = error.details() if hasattr(error, "details") else str(error)
        return cls(code if code is not None else grpc.StatusCode.UNKNOWN, details or "")


@dataclasses.dataclass(frozen=True)
class StepResult:
    """The scores of one step (a stream step or one step of ScoreEpisode).

    reward is normalized_reward or raw_reward, as the session asked.
    similarity and score have one entry per subtask (m). failed is set by the
    monotonic cursor. episode_restarted is True on the first result after the
    session reopened itself on a new stream (its window and cursor started
    over: this step is step 0 of a new episode on the server).
    confidence (in [0, 1]) says how familiar the window looks to the model: the
    share of held-out expert windows at least as unfamiliar; low means the
    reward is an extrapolation here. novelty is the distance behind it. Both
    are None for models trained without confidence references.
    """
    step_index: int
    reward: float
    normalized_reward: float
    raw_reward: float
    subtask: int
    subtask_instruction: str
    similarity: Tuple[float, ...]
    score: Tuple[float, ...]
    failed: bool
    model_version: int
    server_us: int = 0  # server-side time of a stream step (0 for ScoreEpisode)
    episode_restarted: bool = False
    confidence: Optional[float] = None
    novelty: Optional[float] = None

    @classmethod
    def from_proto(cls, step, episode_restarted: bool = False) -> "StepResult":
        return cls(step_index=int(step.step_index),
                   reward=float(step.reward),
                   normalized_reward=float(step.normalized_reward),
                   raw_reward=float(step.raw_reward),
                   subtask=int(step.subtask),
                   subtask_instruction=step.subtask_instruction,
                   similarity=tuple(step.similarity),
                   score=tuple(step.score),
                   failed=bool(step.failed),
                   model_version=int(step.model_version),
                   server_us=int(step.timing.total_us) if step.HasField("timing") else 0,
                   episode_restarted=episode_restarted,
                   confidence=float(step.confidence) if step.HasField("confidence") else None,
                   novelty=float(step.novelty) if step.HasField("novelty") else None)


@dataclasses.dataclass(frozen=True)
class SessionInfo:
    """What the server answered to SessionStart (SessionStarted)."""
    model_name: str
    model_version: int             # the version the session is pinned to
    cameras: Tuple[str, ...]       # the order of positional frames
    instructions: Tuple[str, ...]  # the subtasks scored
    frame_size: int                # frames must be frame_size x frame_size x 3
    window: int                    # frames per state
    session_id: str                # the server's id, for logs
    idle_timeout_s: float          # the session expires after this idle time (0 = never)

    @classmethod
    def from_proto(cls, started) -> "SessionInfo":
        return cls(model_name=started.model_name,
                   model_version=int(started.model_version),
                   cameras=tuple(started.cameras),
                   instructions=tuple(started.instructions),
                   frame_size=int(started.frame_size),
                   window=int(started.window),
                   session_id=started.session_id,
                   idle_timeout_s=started.idle_timeout_ms / 1000.0)


@dataclasses.dataclass(frozen=True)
class EpisodeScores:
    """ScoreEpisode's answer for one call: the pinned version and one list of
    step results per episode, in request order."""
    model_name: str
    model_version: int
    instructions: Tuple[str, ...]
    episodes: Tuple[Tuple[StepResult, ...], ...]
    compute_us: int


@dataclasses.dataclass(frozen=True)
class SubtaskResult:
    """InferSubtask's answer: the subtask of the last step of the window."""
    model_name: str
    model_version: int
    subtask: int
    subtask_instruction: str
    instructions: Tuple[str, ...]
    similarity: Tuple[float, ...]
    score: Tuple[float, ...]
    raw_reward: float
    normalized_reward: float
    confidence: Optional[float] = None  # as StepResult.confidence
    novelty: Optional[float] = None


@dataclasses.dataclass(frozen=True)
class VersionInfo:
    """One version of a model: state is "LOADING", "READY", "FAILED",
    "UNLOADED" (or "UNKNOWN"); error says why it FAILED; manifest is the
    artefact's manifest.json, parsed (READY only, else {})."""
    version: int
    state: str
    error: str
    load_attempts: int
    manifest: Dict

    @property
    def frame_size(self) -> Optional[int]:
        """The model's frame size from the manifest (None if not READY)."""
        size = self.manifest.get("architecture", {}).get("frame_size")
        return int(size) if size is not None else None

    @property
    def cameras(self) -> Tuple[str, ...]:
        return tuple(self.manifest.get("architecture", {}).get("cameras", ()))


@dataclasses.dataclass(frozen=True)
class ModelInfo:
    """One model of the repository (ModelStatus)."""
    name: str
    versions: Tuple[VersionInfo, ...]  # ascending version
    labels: Dict[str, int]
    default_version: int               # what a request with no version gets; 0 = none ready
    canary_share: float

    def version(self, version: int) -> Optional[VersionInfo]:
        """The VersionInfo of `version`, or None."""
        for v in self.versions:
            if v.version == version:
                return v
        return None

    @classmethod
    def from_proto(cls, status, state_names) -> "ModelInfo":
        versions = []
        for v in status.versions:
            manifest = {}
            if v.manifest_json:
                try:
                    manifest = json.loads(v.manifest_json)
                except ValueError:
                    manifest = {}
            state = state_names.get(v.state, "VERSION_STATE_UNKNOWN")
            versions.append(VersionInfo(version=int(v.version),
                                        state=state.replace("VERSION_STATE_", ""),
                                        error=v.error,
                                        load_attempts=int(v.load_attempts),
                                        manifest=manifest))
        return cls(name=status.name,
                   versions=tuple(versions),
                   labels=dict(status.labels),
                   default_version=int(status.default_version),
                   canary_share=float(status.canary_share))
