"""Session: one Score stream of the reward server (one episode session).

The stream is strictly request/reply (docs/SERVER.md, "The Score stream"):
SessionStart -> SessionStarted, then StepRequest{step_index 0, 1, ...} ->
StepResult, ResetRequest -> ResetDone, and a half-close at the end. A step
whose frames the server refuses is answered in the stream (StreamError) and
the stream stays open; protocol errors and session ends finish the stream
with a status.

Thread safety: a Session is used by one thread at a time (its replies are
read by a background thread of its own). Sessions of one Client may run in
parallel threads.
"""

import logging
import queue
import random
import threading
import time
from typing import Optional

import grpc

from reds_client import _frames
from reds_client._types import RedsError, SessionInfo, StepResult, status_code

_LOG = logging.getLogger("reds_client")
_END = object()  # the request queue's sentinel: half-close


class _Finished:
    """The reader thread's last item: the stream's final status."""

    def __init__(self, error: Optional[RedsError]):
        self.error = error  # None = OK


class _Stream:
    """One Score call. Requests go through a queue that gRPC consumes; replies
    come back through a queue that a reader thread fills, so a caller can wait
    for a reply with a timeout (the per-step deadline)."""

    def __init__(self, stub, metadata):
        self._requests = queue.Queue()
        self._replies = queue.Queue()
        self._call = stub.Score(iter(self._requests.get, _END), metadata=metadata)
        self.finished = False
        self.error: Optional[RedsError] = None  # the final status once finished (None = OK)
        self._reader = threading.Thread(target=self._read, name="reds-score-reader", daemon=True)
        self._reader.start()

    def _read(self):
        try:
            for reply in self._call:
                self._replies.put(reply)
            self._replies.put(_Finished(None))
        except grpc.RpcError as e:
            self._replies.put(_Finished(RedsError.from_rpc_error(e)))
        except Exception as e:  # noqa: BLE001 - a reader must always report an end
            self._replies.put(_Finished(RedsError(grpc.StatusCode.UNKNOWN, repr(e))))

    def _take_finish(self, item: _Finished) -> None:
        self.finished = True
        self.error = item.error
        self._requests.put(_END)  # releases gRPC's request thread

    def exchange(self, request, timeout: float, what: str):
        """Sends `request` and returns the server's reply.

        Raises RedsError: the stream's final status if the server finished it
        (UNAVAILABLE when the server went away), ABORTED if it ended OK without
        a reply, DEADLINE_EXCEEDED (and cancels the stream) if no reply came
        within `timeout` seconds.
        """
        if self.finished:
            raise self.error or RedsError(grpc.StatusCode.FAILED_PRECONDITION,
                                          "the stream is closed")
        self._requests.put(request)
        try:
            item = self._replies.get(timeout=timeout)
        except queue.Empty:
            self.cancel()
            self.error = RedsError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                   f"no reply to {what} within {timeout:g} s (stream cancelled)")
            raise self.error from None
        if isinstance(item, _Finished):
            self._take_finish(item)
            if self.error is None:
                self.error = RedsError(grpc.StatusCode.ABORTED,
                                       f"the server ended the stream without answering {what}")
            raise self.error
        return item

    def close(self, timeout: float) -> Optional[RedsError]:
        """Half-closes and waits for the final status (None = OK)."""
        if self.finished:
            return None
        self._requests.put(_END)
        deadline = time.monotonic() + timeout
        while True:
            try:
                item = self._replies.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                self.cancel()
                return RedsError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                 f"the server did not end the stream within {timeout:g} s")
            if isinstance(item, _Finished):
                self._take_finish(item)
                return item.error
            # A reply nobody asked for (cannot happen with a request/reply
            # server): skip it.

    def cancel(self) -> None:
        if not self.finished:
            self.finished = True
            self._call.cancel()
            self._requests.put(_END)


class Session:
    """One episode session on a Score stream; made by Client.session().

    Properties (from the server's SessionStarted): info, cameras, frame_size,
    instructions, window, model_version, session_id. next_step_index is the
    step_index the next step() sends.
    """

    def __init__(self, client, start, deadline: float, resize, reopen: bool, reopen_attempts: int,
                 back_off: bool = False, max_back_off: float = 2.0):
        if back_off and not max_back_off > 0:
            raise RedsError(grpc.StatusCode.INVALID_ARGUMENT, "max_back_off must be > 0 with back_off")
        self._client = client
        self._start = start                  # reds.v1.SessionStart, reused to reopen
        self._deadline = float(deadline)     # seconds per exchange
        self._resize = _frames.resize_mode(resize)
        self._reopen_enabled = reopen
        self._reopen_attempts = max(1, reopen_attempts)
        self._stream: Optional[_Stream] = None
        self._info: Optional[SessionInfo] = None
        self._next_step = 0
        self._restart_pending = False  # the next result gets episode_restarted=True
        self._closed = False
        self.reopen_count = 0          # how often the session reopened itself
        # Back-off after refusals for load (back_off=True).
        self._back_off = back_off
        self._max_back_off = float(max_back_off)
        self._refusals_in_a_row = 0
        self._back_off_until = 0.0     # time.monotonic() before which nothing is sent
        self._jitter = random.Random()
        self._open()

    # ------------------------------------------------------------ properties
    @property
    def info(self) -> SessionInfo:
        return self._info

    @property
    def cameras(self):
        return self._info.cameras

    @property
    def frame_size(self) -> int:
        return self._info.frame_size

    @property
    def instructions(self):
        return self._info.instructions

    @property
    def window(self) -> int:
        return self._info.window

    @property
    def model_version(self) -> int:
        return self._info.model_version

    @property
    def session_id(self) -> str:
        return self._info.session_id

    @property
    def next_step_index(self) -> int:
        return self._next_step

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ API
    def step(self, frames) -> StepResult:
        """Scores the next step (step_index = next_step_index) and returns its result.

        `frames`: one frame per camera (see reds_client frames: an (H, W, 3)
        uint8 RGB array for a one-camera model, a dict {camera: frame}, or a
        list in `cameras` order; arrays or PNG/JPEG bytes).

        Raises RedsError:
          INVALID_ARGUMENT (or RESOURCE_EXHAUSTED) for frames the client or
          the server refuses: the step is not consumed, the session stays
          usable (send it again); error.step_index names the step.
          A refusal for load (RESOURCE_EXHAUSTED) carries the server's
          estimate of when to try again (error.retry_after, seconds). With
          back_off=True the session then waits before sending again: the
          k-th refusal in a row waits retry_after * 2**(k-1) (at most
          max_back_off, +-25 % jitter), and a step() meanwhile raises
          RESOURCE_EXHAUSTED ("backing off", retry_after = the time left)
          without sending anything.
          UNAVAILABLE if the stream died and reopening failed (the next step
          tries again); other codes when the server ended the session (e.g.
          FAILED_PRECONDITION after idle expiry): the session is then over.
        If the stream died with UNAVAILABLE (server gone or draining), the
        session reopens itself with the same SessionStart (same model, version
        or label, cameras, task, options, routing key) and sends this frame
        as step 0 of the new stream: the result has episode_restarted=True
        and step_index 0.
        """
        self._check_open()
        left = self._back_off_until - time.monotonic()
        if left > 0:
            raise RedsError(grpc.StatusCode.RESOURCE_EXHAUSTED,
                            f"backing off after the server refused {self._refusals_in_a_row} "
                            f"step(s) in a row for load: {left * 1000:.0f} ms left; nothing sent",
                            step_index=self._next_step, retry_after=left)
        if self._stream.finished and self._can_reopen(self._stream.error):
            self._reopen()
        request = self._step_request(frames)
        try:
            reply = self._stream.exchange(request, self._deadline, f"step {self._next_step}")
        except RedsError as e:
            if not self._can_reopen(e):
                if e.step_index is None:
                    e.step_index = self._next_step
                raise
            self._reopen()
            request = self._step_request(frames)
            reply = self._stream.exchange(request, self._deadline, f"step {self._next_step}")
        return self._step_result(reply)

    def reset(self) -> None:
        """Starts a new episode on the session (step_index from 0; same pinned
        version). A dead stream (UNAVAILABLE) is reopened instead."""
        self._check_open()
        if self._stream.finished and self._can_reopen(self._stream.error):
            self._reopen()
            self._restart_pending = False  # a reset wanted a new episode anyway
            return
        request = self._client._pb.ScoreRequest(reset=self._client._pb.ResetRequest())
        try:
            reply = self._stream.exchange(request, self._deadline, "reset")
        except RedsError as e:
            if not self._can_reopen(e):
                raise
            self._reopen()
            self._restart_pending = False
            return
        kind = reply.WhichOneof("kind")
        if kind == "error":
            raise RedsError(status_code(reply.error.code), reply.error.message)
        if kind != "reset":
            self._stream.cancel()
            raise RedsError(grpc.StatusCode.INTERNAL, f"expected ResetDone, got {kind}")
        self._next_step = 0

    def close(self) -> None:
        """Half-closes the stream and waits for the server's final status.
        Idempotent. Raises RedsError if the server ended the stream with an
        error that no earlier call reported."""
        if self._closed:
            return
        self._closed = True
        if self._stream is not None:
            error = self._stream.close(self._deadline)
            if error is not None:
                raise error

    def cancel(self) -> None:
        """Ends the session at once (the stream is cancelled)."""
        self._closed = True
        if self._stream is not None:
            self._stream.cancel()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.cancel()

    def __del__(self):
        try:
            if not self._closed and self._stream is not None:
                self._stream.cancel()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass

    def __repr__(self) -> str:
        if self._info is None:
            return "Session(not started)"
        return (f"Session(model={self._info.model_name!r}, version={self._info.model_version}, "
                f"id={self._info.session_id!r}, next_step={self._next_step})")

    # ------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RedsError(grpc.StatusCode.FAILED_PRECONDITION, "the session is closed")
        if self._stream.finished and not self._can_reopen(self._stream.error):
            error = self._stream.error
            reason = f" ({error})" if error is not None else ""
            code = error.code if error is not None else grpc.StatusCode.FAILED_PRECONDITION
            raise RedsError(code, f"the session has ended{reason}; open a new one")

    def _can_reopen(self, error: Optional[RedsError]) -> bool:
        return (self._reopen_enabled and error is not None and
                error.code == grpc.StatusCode.UNAVAILABLE)

    def _step_request(self, frames):
        pb = self._client._pb
        try:
            step_frames = _frames.to_step_frames(pb, frames, self._info.cameras,
                                                 self._info.frame_size, self._resize)
        except RedsError as e:
            e.step_index = self._next_step
            raise
        return pb.ScoreRequest(step=pb.StepRequest(step_index=self._next_step, frames=step_frames))

    def _step_result(self, reply) -> StepResult:
        kind = reply.WhichOneof("kind")
        if kind == "error":
            retry_ms = int(reply.error.retry_after_ms)
            error = RedsError(status_code(reply.error.code), reply.error.message,
                              step_index=int(reply.error.step_index),
                              retry_after=retry_ms / 1000.0 if retry_ms > 0 else None)
            self._back_off_after(error)
            raise error
        if kind != "step":
            self._stream.cancel()
            raise RedsError(grpc.StatusCode.INTERNAL, f"expected a step result, got {kind}",
                            step_index=self._next_step)
        if reply.step.step_index != self._next_step:
            self._stream.cancel()
            raise RedsError(grpc.StatusCode.INTERNAL,
                            f"the server answered step {reply.step.step_index}, expected "
                            f"{self._next_step}", step_index=self._next_step)
        self._next_step += 1
        self._refusals_in_a_row = 0
        result = StepResult.from_proto(reply.step, episode_restarted=self._restart_pending)
        self._restart_pending = False
        return result

    def _back_off_after(self, refused: RedsError) -> None:
        """With back_off, a refusal for load that carries a retry estimate
        starts (or doubles) the wait before the next step is sent."""
        if (not self._back_off or refused.code != grpc.StatusCode.RESOURCE_EXHAUSTED or
                not refused.retry_after):
            return
        self._refusals_in_a_row += 1
        k = min(self._refusals_in_a_row, 16)
        wait = min(refused.retry_after * 2 ** (k - 1), self._max_back_off)
        wait *= self._jitter.uniform(0.75, 1.25)
        self._back_off_until = time.monotonic() + wait

    def _open(self) -> None:
        """Opens a stream and sends SessionStart; raises the stream's status
        (e.g. NOT_FOUND for an unknown model)."""
        stream = _Stream(self._client._reward, self._client._metadata)
        pb = self._client._pb
        try:
            reply = stream.exchange(pb.ScoreRequest(start=self._start), self._deadline,
                                    "SessionStart")
        except RedsError:
            stream.cancel()
            raise
        kind = reply.WhichOneof("kind")
        if kind != "started":
            stream.cancel()
            message = reply.error.message if kind == "error" else f"got {kind}"
            raise RedsError(grpc.StatusCode.INTERNAL, f"expected SessionStarted: {message}")
        self._stream = stream
        self._info = SessionInfo.from_proto(reply.started)
        self._next_step = 0

    def _reopen(self) -> None:
        """Replaces a stream that died with UNAVAILABLE by a new one (retried
        with back-off while the server answers UNAVAILABLE, within the
        deadline); the next result is marked episode_restarted."""
        old_error = self._stream.error if self._stream is not None else None
        old_id = self._info.session_id if self._info is not None else "?"
        give_up = time.monotonic() + self._deadline
        delay = 0.05
        for attempt in range(self._reopen_attempts):
            try:
                self._open()
                break
            except RedsError as e:
                if e.code != grpc.StatusCode.UNAVAILABLE or attempt + 1 == self._reopen_attempts:
                    raise
                if time.monotonic() + delay > give_up:
                    raise
                time.sleep(delay)
                delay *= 2
        self._restart_pending = True
        self.reopen_count += 1
        _LOG.warning("session %s ended (%s); reopened as session %s on model %s version %d",
                     old_id, old_error, self._info.session_id, self._info.model_name,
                     self._info.model_version)
