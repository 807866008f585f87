"""Client: one gRPC channel to the reward server (or to several replicas).

Thread safety: a Client is thread-safe (one channel shared by every call and
session); each Session is used by one thread at a time.
"""

import ipaddress
import os
import socket
from typing import Iterable, List, Optional, Sequence, Union

import grpc

from reds_client import _frames
from reds_client._session import Session
from reds_client._types import (EpisodeScores, ModelInfo, RedsError, StepResult, SubtaskResult)

try:
    from reds.v1 import reward_pb2 as _pb
    from reds.v1 import reward_pb2_grpc as _pb_grpc
except ImportError as _e:  # pragma: no cover - depends on the build
    raise ImportError(
        "reds_client needs the generated stubs (reds/v1/reward_pb2.py): build them with "
        "`cmake --build build --target reds_python_client` and put build/client/python on "
        f"PYTHONPATH ({_e})") from _e

_REWARD_KINDS = {"normalized": _pb.REWARD_KIND_NORMALIZED, "raw": _pb.REWARD_KIND_RAW}
_VERSION_STATE_NAMES = {value: name for name, value in _pb.VersionState.items()}


def _split_host_port(address: str):
    """("host", "port") of "host:port" or "[v6]:port"."""
    if address.startswith("["):
        host, sep, port = address[1:].partition("]:")
    else:
        host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"address {address!r} is not host:port")
    return host, port


def _address_list(address: Union[str, Sequence[str]]) -> Optional[List[str]]:
    """The "host:port" entries of a list address (see channel_target), else None."""
    if isinstance(address, str):
        if "," not in address or ":/" in address or address.startswith(("ipv4:", "ipv6:")):
            return None
        address = [a.strip() for a in address.split(",") if a.strip()]
    addresses = list(address)
    return addresses if len(addresses) > 1 else None


def channel_target(address: Union[str, Sequence[str]]) -> str:
    """The gRPC target of `address`.

    A string is used as it is ("127.0.0.1:50051", "dns:///reds.internal:50051",
    "ipv4:10.0.0.1:50051,10.0.0.2:50051", ...), except that a comma-separated
    "host:port,host:port" without a scheme counts as a list. A list of
    "host:port" becomes one "ipv4:" (or "ipv6:") target with every address,
    so the channel balances over them; host names in a list are resolved
    once, here (use a "dns:///" target to follow DNS changes).
    """
    addresses = _address_list(address)
    if addresses is None:
        if isinstance(address, str):
            return address
        if not list(address):
            raise ValueError("no server address given")
        return list(address)[0]
    families, literals = set(), []
    for a in addresses:
        host, port = _split_host_port(a)
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            try:
                infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
            except socket.gaierror as e:
                raise ValueError(f"cannot resolve {host!r} of address {a!r}: {e}") from None
            infos.sort(key=lambda info: info[0] != socket.AF_INET)  # IPv4 first
            ip = ipaddress.ip_address(infos[0][4][0])
        families.add(ip.version)
        literals.append(f"{ip}:{port}" if ip.version == 4 else f"[{ip}]:{port}")
    if len(families) > 1:
        raise ValueError(f"addresses {addresses} mix IPv4 and IPv6: gRPC balances over one family")
    return ("ipv4:" if 4 in families else "ipv6:") + ",".join(literals)


def _read_pem(value) -> Optional[bytes]:
    """PEM bytes of a file path, or the PEM text/bytes themselves."""
    if value is None:
        return None
    if isinstance(value, bytes):
        return value
    text = os.fspath(value)
    if "-----BEGIN" in text:
        return text.encode()
    with open(text, "rb") as f:
        return f.read()


class Client:
    """A client of the REDS reward server (reds.v1.RewardService, ModelService).

    Args:
      address: "host:port", any gRPC target ("dns:///host:port"), or a list of
        "host:port" replicas (see channel_target()).
      token: an access token, sent as "authorization: Bearer <token>" on every
        call (the server's --tokens; docs/SERVER.md "Security").
      tls_ca: the CA that signed the server's certificate (a PEM file path or
        PEM bytes): turns TLS on. tls=True uses the system roots instead.
      load_balancing: "round_robin" (sessions and calls spread over every
        address the target resolves to) or "pick_first" (gRPC's default: one
        address, the others as fallback). None: round_robin for several
        addresses (a list, or an ipv4:/ipv6: target), gRPC's default otherwise.
      tls_cert, tls_key: a client certificate and key (mutual TLS).
      tls_server_name: the name expected in the server's certificate (for a
        list of replicas on one host: that host; on several hosts: required).
      deadline: seconds per unary call, and per exchange (start, step,
        reset) of a session unless Client.session() says otherwise.
      max_message_bytes: largest message sent or received.
      channel_options: further (name, value) gRPC channel arguments.
    The channel connects lazily: the first call (or wait_for_ready) connects.
    """

    def __init__(self, address: Union[str, Sequence[str]], token: Optional[str] = None,
                 tls_ca=None, load_balancing: Optional[str] = None, *, tls: bool = False,
                 tls_cert=None, tls_key=None, tls_server_name: Optional[str] = None,
                 deadline: float = 30.0, max_message_bytes: int = 16 << 20,
                 channel_options: Iterable = ()):
        if not isinstance(address, str):
            address = list(address)
        replicas = _address_list(address)
        self.target = channel_target(address)
        if load_balancing is None and (replicas or self.target.startswith(("ipv4:", "ipv6:"))):
            load_balancing = "round_robin"
        use_tls = tls or tls_ca is not None or tls_cert is not None
        if use_tls and replicas and not tls_server_name:
            # An ipv4:/ipv6: target's default authority is the whole address
            # list, which no certificate names: check the replicas' common host.
            hosts = {_split_host_port(a)[0] for a in replicas}
            if len(hosts) != 1:
                raise ValueError(f"TLS to replicas on different hosts ({', '.join(sorted(hosts))}) "
                                 "needs tls_server_name: the name their certificates share")
            tls_server_name = hosts.pop()
        if load_balancing not in (None, "round_robin", "pick_first"):
            raise ValueError(f"load_balancing must be 'round_robin' or 'pick_first', not "
                             f"{load_balancing!r}")
        self.load_balancing = load_balancing
        self.deadline = float(deadline)
        options = [
            ("grpc.max_send_message_length", max_message_bytes),
            ("grpc.max_receive_message_length", max_message_bytes),
            # Come back quickly after a server restart (gRPC's default back-off
            # starts at 1 s and grows to 120 s), as the C++ client does. The
            # "min" is gRPC's deadline of one connection attempt, handshake
            # included: it keeps gRPC's 20 s, or a server whose handshake takes
            # longer than it (TLS, a far link, a loaded machine) is never reached.
            ("grpc.initial_reconnect_backoff_ms", 100),
            ("grpc.min_reconnect_backoff_ms", 20000),
            ("grpc.max_reconnect_backoff_ms", 2000),
        ]
        if load_balancing is not None:
            options.append(("grpc.lb_policy_name", load_balancing))
        if tls_server_name:
            options.append(("grpc.ssl_target_name_override", tls_server_name))
        options.extend(channel_options)
        if use_tls:
            credentials = grpc.ssl_channel_credentials(root_certificates=_read_pem(tls_ca),
                                                       private_key=_read_pem(tls_key),
                                                       certificate_chain=_read_pem(tls_cert))
            self._channel = grpc.secure_channel(self.target, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(self.target, options=options)
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self._pb = _pb
        self._reward = _pb_grpc.RewardServiceStub(self._channel)
        self._models = _pb_grpc.ModelServiceStub(self._channel)

    # ---------------------------------------------------------------- channel
    def wait_for_ready(self, timeout: float = 10.0) -> None:
        """Waits until the channel is connected; RedsError(DEADLINE_EXCEEDED) otherwise."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise RedsError(grpc.StatusCode.DEADLINE_EXCEEDED,
                            f"server {self.target} not reachable within {timeout:g} s") from None

    def close(self) -> None:
        """Closes the channel (open sessions end with CANCELLED)."""
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def channel(self) -> grpc.Channel:
        return self._channel

    # ----------------------------------------------------------- ModelService
    def list_models(self, deadline: Optional[float] = None) -> List[ModelInfo]:
        """Every model of the repository, by name, with versions, states and labels."""
        response = self._unary(self._models.ListModels, _pb.ListModelsRequest(), deadline)
        return [ModelInfo.from_proto(m, _VERSION_STATE_NAMES) for m in response.models]

    def get_model(self, name: str, deadline: Optional[float] = None) -> ModelInfo:
        """One model; RedsError(NOT_FOUND) for an unknown one."""
        return ModelInfo.from_proto(self._unary(self._models.GetModel,
                                                _pb.GetModelRequest(name=name), deadline),
                                    _VERSION_STATE_NAMES)

    # --------------------------------------------------------- RewardService
    def session(self, model: str, label: Optional[str] = None, version: Optional[int] = None,
                cameras: Optional[Sequence[str]] = None, task: Optional[str] = None,
                instructions: Optional[Sequence[str]] = None, monotonic: bool = False,
                deadline: Optional[float] = None, *, reward_kind: str = "normalized",
                routing_key: Optional[str] = None, resize=False, reopen: bool = True,
                reopen_attempts: int = 5, back_off: bool = False,
                max_back_off: float = 2.0) -> Session:
        """Opens a Score session (one episode stream) and returns it once the
        server answered SessionStarted.

        Args:
          model, label, version: the model; at most one of label and version;
            neither = the latest ready version (or the canary split's pick).
          cameras: the camera names the session sends (exactly the model's, any
            order); None = the model's cameras in its order (Session.cameras).
          task / instructions: a training task of the model, or the ordered
            subtask instructions of another task; neither = the first task.
          monotonic: the monotonic subtask cursor (sets StepResult.failed).
          deadline: seconds per exchange (start, each step, reset); None =
            the client's deadline. A step without a reply in time cancels the
            session with DEADLINE_EXCEEDED.
          reward_kind: "normalized" (default) or "raw": which value is
            StepResult.reward.
          routing_key: canary routing key (e.g. a robot id).
          resize: False (frames must be frame_size x frame_size), True/"area"
            or "nearest": resize frames of another size on the client.
          reopen: reopen the stream on UNAVAILABLE (see Session.step).
          reopen_attempts: opening tries per reopen while the server answers
            UNAVAILABLE.
          back_off: after a step refused for load, wait the server's retry
            estimate (doubling with each refusal in a row, at most
            max_back_off seconds) before sending again (see Session.step).
        Raises:
          RedsError with the server's code: NOT_FOUND (unknown model, version
          or task), INVALID_ARGUMENT (unknown label, bad cameras),
          FAILED_PRECONDITION (label on a version that is not ready),
          UNAVAILABLE (server down, draining, or the version still loading),
          UNAUTHENTICATED (no or unknown token).
        """
        start = _pb.SessionStart(model=self._model_spec(model, label, version),
                                 cameras=list(cameras or ()),
                                 task=self._task_spec(task, instructions),
                                 options=self._score_options(monotonic, reward_kind),
                                 routing_key=routing_key or "")
        return Session(self, start, self.deadline if deadline is None else deadline,
                       resize=resize, reopen=reopen, reopen_attempts=reopen_attempts,
                       back_off=back_off, max_back_off=max_back_off)

    def score_episodes(self, model: str, episodes: Sequence[Sequence], label: Optional[str] = None,
                       version: Optional[int] = None, cameras: Optional[Sequence[str]] = None,
                       task: Optional[str] = None, instructions: Optional[Sequence[str]] = None,
                       monotonic: bool = False, deadline: Optional[float] = None, *,
                       reward_kind: str = "normalized", resize=False,
                       batch_size: int = 0) -> EpisodeScores:
        """Scores whole episodes in one ScoreEpisode call (replay buffers).

        `episodes` is a list of episodes, each a list of steps, each step's
        frames in any form Session.step takes. With resize the client asks
        GetModel for the frame size of the version it expects to be served.
        The scores equal those of a Score stream over the same frames.
        """
        mode = _frames.resize_mode(resize)
        frame_size, known_cameras = None, list(cameras) if cameras else None
        if mode is not None:
            frame_size, model_cameras = self._frame_size_and_cameras(model, label, version,
                                                                     deadline)
            known_cameras = known_cameras or model_cameras
        request = _pb.ScoreEpisodeRequest(
            model=self._model_spec(model, label, version), cameras=list(cameras or ()),
            task=self._task_spec(task, instructions),
            options=self._score_options(monotonic, reward_kind), batch_size=batch_size)
        for e, steps in enumerate(episodes):
            episode = request.episodes.add()
            for t, frames in enumerate(steps):
                try:
                    episode.steps.append(_frames.to_step_frames(_pb, frames, known_cameras,
                                                                frame_size, mode))
                except RedsError as err:
                    raise RedsError(err.code, f"episode {e} step {t}: {err.message}") from None
        response = self._unary(self._reward.ScoreEpisode, request, deadline)
        return EpisodeScores(
            model_name=response.model_name, model_version=int(response.model_version),
            instructions=tuple(response.instructions),
            episodes=tuple(tuple(StepResult.from_proto(s) for s in ep.steps)
                           for ep in response.episodes),
            compute_us=int(response.compute_us))

    def score_episode(self, model: str, steps: Sequence, **kwargs) -> List[StepResult]:
        """Scores one episode (a list of steps of frames) in one ScoreEpisode
        call; the keyword arguments are those of score_episodes()."""
        return list(self.score_episodes(model, [steps], **kwargs).episodes[0])

    def infer_subtask(self, model: str, steps: Sequence, label: Optional[str] = None,
                      version: Optional[int] = None, cameras: Optional[Sequence[str]] = None,
                      task: Optional[str] = None, instructions: Optional[Sequence[str]] = None,
                      deadline: Optional[float] = None, *, resize=False) -> SubtaskResult:
        """The subtask of the last of `steps` (1 to window steps of frames,
        oldest first; fewer are padded by repeating the first)."""
        mode = _frames.resize_mode(resize)
        frame_size, known_cameras = None, list(cameras) if cameras else None
        if mode is not None:
            frame_size, model_cameras = self._frame_size_and_cameras(model, label, version,
                                                                     deadline)
            known_cameras = known_cameras or model_cameras
        request = _pb.InferSubtaskRequest(
            model=self._model_spec(model, label, version), cameras=list(cameras or ()),
            task=self._task_spec(task, instructions),
            frames=[_frames.to_step_frames(_pb, f, known_cameras, frame_size, mode) for f in steps])
        r = self._unary(self._reward.InferSubtask, request, deadline)
        return SubtaskResult(model_name=r.model_name, model_version=int(r.model_version),
                             subtask=int(r.subtask), subtask_instruction=r.subtask_instruction,
                             instructions=tuple(r.instructions), similarity=tuple(r.similarity),
                             score=tuple(r.score), raw_reward=float(r.raw_reward),
                             normalized_reward=float(r.normalized_reward),
                             confidence=float(r.confidence) if r.HasField("confidence") else None,
                             novelty=float(r.novelty) if r.HasField("novelty") else None)

    # -------------------------------------------------------------- internals
    def _unary(self, method, request, deadline: Optional[float]):
        try:
            return method(request, timeout=self.deadline if deadline is None else deadline,
                          metadata=self._metadata)
        except grpc.RpcError as e:
            raise RedsError.from_rpc_error(e) from None

    @staticmethod
    def _model_spec(model: str, label: Optional[str], version: Optional[int]):
        if label is not None and version is not None:
            raise RedsError(grpc.StatusCode.INVALID_ARGUMENT,
                            f"give a version or a label of model '{model}', not both")
        spec = _pb.ModelSpec(name=model)
        if version is not None:
            spec.version = int(version)
        if label is not None:
            spec.label = label
        return spec

    @staticmethod
    def _task_spec(task: Optional[str], instructions: Optional[Sequence[str]]):
        if isinstance(instructions, str):
            raise RedsError(grpc.StatusCode.INVALID_ARGUMENT,
                            "instructions must be a list of subtask instructions, not one string")
        return _pb.TaskSpec(task=task or "", instructions=list(instructions or ()))

    @staticmethod
    def _score_options(monotonic: bool, reward_kind: str):
        if reward_kind not in _REWARD_KINDS:
            raise RedsError(grpc.StatusCode.INVALID_ARGUMENT,
                            f"reward_kind must be 'normalized' or 'raw', not {reward_kind!r}")
        return _pb.ScoreOptions(monotonic=bool(monotonic), reward_kind=_REWARD_KINDS[reward_kind])

    def _frame_size_and_cameras(self, model: str, label: Optional[str], version: Optional[int],
                                deadline: Optional[float]):
        """Frame size and cameras of the version a request would get (GetModel)."""
        info = self.get_model(model, deadline)
        if version is not None:
            wanted = int(version)
        elif label is not None:
            if label not in info.labels:
                raise RedsError(grpc.StatusCode.INVALID_ARGUMENT,
                                f"model '{model}' has no label '{label}'")
            wanted = info.labels[label]
        else:
            wanted = info.default_version
        v = info.version(wanted)
        if v is None or v.frame_size is None:
            raise RedsError(grpc.StatusCode.FAILED_PRECONDITION,
                            f"model '{model}' has no ready version to take the frame size from "
                            f"(wanted version {wanted})")
        return v.frame_size, list(v.cameras) or None
