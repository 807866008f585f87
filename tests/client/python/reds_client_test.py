"""Tests of the Python client (reds_client) against real reds-server processes.

One tiny model (server_fixture.make_model) and six servers on 127.0.0.1, all
over the same repository: "main" for sessions, episodes and errors; "a" and
"b" as replicas behind round_robin; "c" and "d" for failover (c is killed);
"secure" with TLS and an access token file. Run by CTest as python_client
(client/python/CMakeLists.txt), with /usr/bin/python3 and PYTHONPATH =
build/client/python.
"""

import math
import os
import shutil
import tempfile
import threading
import time
import unittest
from concurrent import futures

import grpc
import numpy as np

import reds_client
import server_fixture as fx
from reds.v1 import reward_pb2, reward_pb2_grpc

_tmp = None
_model = None
_servers = {}
_token = "robot-token-3f9c1a7e"
_certs = None


def setUpModule():
    global _tmp, _model, _servers, _certs
    _tmp = tempfile.mkdtemp(prefix="reds-python-client-")
    _model = fx.make_model(_tmp)
    _certs = fx.make_certificates(os.path.join(_tmp, "certs"))
    tokens = os.path.join(_tmp, "tokens.txt")
    with open(tokens, "w") as f:
        f.write(f"robot score {fx.hash_token(_token)}\n")
    _servers = fx.start_servers(_model["repository"], _tmp, {
        "main": [], "a": [], "b": [], "c": [], "d": [],
        "secure": [f"--tokens={tokens}", f"--tls_cert={_certs['cert']}",
                   f"--tls_key={_certs['key']}"],
    })


def tearDownModule():
    for server in _servers.values():
        server.stop()
    if _tmp is not None:
        shutil.rmtree(_tmp, ignore_errors=True)


def random_episode(steps: int, seed: int, size: int = fx.FRAME_SIZE) -> np.ndarray:
    """(steps, cameras, size, size, 3) uint8 frames."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(steps, len(fx.CAMERAS), size, size, 3), dtype=np.uint8)


def named(step: np.ndarray) -> dict:
    return {camera: step[i] for i, camera in enumerate(fx.CAMERAS)}


def stream(client: reds_client.Client, episode: np.ndarray, **kwargs):
    with client.session(fx.MODEL, **kwargs) as session:
        return [session.step(named(step)) for step in episode]


class ClientTestCase(unittest.TestCase):
    server = "main"

    def setUp(self):
        self.client = reds_client.Client(_servers[self.server].address, deadline=20)
        self.addCleanup(self.client.close)

    def assertResultsClose(self, got, want, tol=1e-5):
        self.assertEqual(len(got), len(want))
        for g, w in zip(got, want):
            self.assertEqual(g.step_index, w.step_index)
            self.assertEqual(g.subtask, w.subtask)
            self.assertEqual(g.subtask_instruction, w.subtask_instruction)
            self.assertAlmostEqual(g.reward, w.reward, delta=tol)
            self.assertAlmostEqual(g.raw_reward, w.raw_reward, delta=tol)
            self.assertAlmostEqual(g.normalized_reward, w.normalized_reward, delta=tol)
            self.assertEqual(len(g.similarity), len(w.similarity))
            for a, b in zip(g.similarity, w.similarity):
                self.assertAlmostEqual(a, b, delta=tol)

    def assertCode(self, code, fn, *args, **kwargs) -> reds_client.RedsError:
        with self.assertRaises(reds_client.RedsError) as ctx:
            fn(*args, **kwargs)
        self.assertEqual(ctx.exception.code, code, str(ctx.exception))
        self.assertTrue(str(ctx.exception).startswith(code.name + ": "), str(ctx.exception))
        return ctx.exception


class ModelsTest(ClientTestCase):
    def test_list_models_shows_the_ready_version_and_its_manifest(self):
        models = self.client.list_models()
        self.assertEqual([m.name for m in models], [fx.MODEL])
        model = models[0]
        self.assertEqual(model.default_version, 1)
        self.assertEqual([(v.version, v.state) for v in model.versions], [(1, "READY")])
        self.assertEqual(model.versions[0].frame_size, fx.FRAME_SIZE)
        self.assertEqual(model.versions[0].cameras, fx.CAMERAS)
        self.assertEqual(self.client.get_model(fx.MODEL).name, fx.MODEL)


class _SlowHandshakeRelay:
    """A TCP relay on 127.0.0.1 that holds the server's first bytes (its HTTP/2
    SETTINGS) back by `delay` seconds: the handshake of a far or busy server."""

    def __init__(self, target: str, delay: float):
        import socket
        self._target = (target.rsplit(":", 1)[0], int(target.rsplit(":", 1)[1]))
        self._delay = delay
        self._stop = threading.Event()
        self._listener = socket.socket()
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(4)
        self._listener.settimeout(0.05)
        self.address = f"127.0.0.1:{self._listener.getsockname()[1]}"
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        import select
        import socket
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except socket.timeout:
                continue
            server = socket.create_connection(self._target)
            held = False
            with client, server:
                while not self._stop.is_set():
                    ready, _, _ = select.select([client, server], [], [], 0.05)
                    done = False
                    for sock in ready:
                        data = sock.recv(65536)
                        if not data:
                            done = True
                            break
                        if sock is server and not held:
                            time.sleep(self._delay)
                            held = True
                        (client if sock is server else server).sendall(data)
                    if done:
                        break

    def close(self):
        self._stop.set()
        self._thread.join()
        self._listener.close()


class SlowHandshakeTest(unittest.TestCase):
    def test_a_server_whose_handshake_is_slow_is_reached(self):
        # Longer than the client's 100 ms reconnect backoff: the connection
        # attempt must not be cut there (gRPC takes min_reconnect_backoff_ms as
        # an attempt's deadline).
        relay = _SlowHandshakeRelay(_servers["main"].address, 0.6)
        self.addCleanup(relay.close)
        client = reds_client.Client(relay.address, deadline=20)
        self.addCleanup(client.close)
        self.assertEqual([m.name for m in client.list_models()], [fx.MODEL])


class SessionTest(ClientTestCase):
    def test_session_started_describes_the_pinned_model(self):
        with self.client.session(fx.MODEL) as session:
            self.assertEqual(session.cameras, fx.CAMERAS)
            self.assertEqual(session.frame_size, fx.FRAME_SIZE)
            self.assertEqual(len(session.instructions), 3)
            self.assertEqual(session.window, 4)
            self.assertEqual(session.model_version, 1)
            self.assertTrue(session.session_id)
            self.assertEqual(session.next_step_index, 0)

    def test_round_trip_steps_reset_and_step_indices(self):
        episode = random_episode(6, seed=1)
        with self.client.session(fx.MODEL) as session:
            first = [session.step(named(step)) for step in episode]
            self.assertEqual([r.step_index for r in first], list(range(6)))
            for r in first:
                for value in (r.reward, r.raw_reward, r.normalized_reward):
                    self.assertTrue(math.isfinite(value), r)
                self.assertEqual(r.reward, r.normalized_reward)  # the default reward kind
                self.assertIn(r.subtask, range(3))
                self.assertEqual(r.subtask_instruction, session.instructions[r.subtask])
                self.assertEqual(len(r.similarity), 3)
                self.assertEqual(len(r.score), 3)
                self.assertEqual(r.model_version, 1)
                self.assertFalse(r.episode_restarted)
                self.assertGreater(r.server_us, 0)
                # A trained model (the fixture's) has confidence references.
                self.assertIsNotNone(r.confidence)
                self.assertGreaterEqual(r.confidence, 0.0)
                self.assertLessEqual(r.confidence, 1.0)
                self.assertGreaterEqual(r.novelty, 0.0)
            self.assertEqual(session.next_step_index, 6)
            session.reset()
            self.assertEqual(session.next_step_index, 0)
            again = [session.step(named(step)) for step in episode]
            # A reset starts a fresh window: the same frames score the same.
            self.assertResultsClose(again, first)

    def test_raw_reward_kind_puts_the_raw_reward_in_reward(self):
        episode = random_episode(2, seed=2)
        for r in stream(self.client, episode, reward_kind="raw"):
            self.assertEqual(r.reward, r.raw_reward)

    def test_frames_by_name_position_array_and_png_agree(self):
        import cv2
        episode = random_episode(3, seed=3)
        by_name = stream(self.client, episode)
        with self.client.session(fx.MODEL) as session:
            backwards = list(reversed(list(enumerate(fx.CAMERAS))))
            reversed_names = [session.step({c: step[i] for i, c in backwards}) for step in episode]
        with self.client.session(fx.MODEL) as session:
            positional = [session.step([step[0], step[1]]) for step in episode]
        with self.client.session(fx.MODEL) as session:
            array = [session.step(step) for step in episode]  # (cameras, H, W, 3)
        with self.client.session(fx.MODEL) as session:
            def png_bytes(rgb):
                return cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
            png = [session.step({c: png_bytes(step[i]) for i, c in enumerate(fx.CAMERAS)})
                   for step in episode]
        for other in (reversed_names, positional, array, png):
            self.assertResultsClose(other, by_name)

    def test_monotonic_cursor_only_advances_one_subtask_at_a_time(self):
        results = stream(self.client, random_episode(12, seed=4), monotonic=True)
        subtasks = [r.subtask for r in results]
        # The cursor starts at 0 and may advance on the first step already.
        for a, b in zip([0] + subtasks, subtasks):
            self.assertIn(b - a, (0, 1), subtasks)

    def test_close_ends_the_session_on_the_server(self):
        server = _servers[self.server]
        self.assertEqual(server.wait_metric("reds_active_sessions", 0), 0)
        with self.client.session(fx.MODEL) as session:
            session.step(named(random_episode(1, seed=5)[0]))
            self.assertEqual(server.metric("reds_active_sessions"), 1)
        self.assertTrue(session.closed)
        self.assertEqual(server.wait_metric("reds_active_sessions", 0), 0)
        self.assertCode(grpc.StatusCode.FAILED_PRECONDITION, session.step,
                        named(random_episode(1, seed=5)[0]))


class UnaryTest(ClientTestCase):
    def test_score_episode_equals_the_streamed_steps(self):
        episode = random_episode(8, seed=10)
        for monotonic in (False, True):
            with self.subTest(monotonic=monotonic):
                streamed = stream(self.client, episode, monotonic=monotonic)
                scored = self.client.score_episode(fx.MODEL, [named(s) for s in episode],
                                                   monotonic=monotonic)
                self.assertResultsClose(scored, streamed)
                self.assertEqual([r.failed for r in scored], [r.failed for r in streamed])

    def test_score_episodes_scores_each_episode_like_alone(self):
        one, two = random_episode(5, seed=11), random_episode(7, seed=12)
        both = self.client.score_episodes(fx.MODEL, [[named(s) for s in one], list(two)])
        self.assertEqual(both.model_version, 1)
        self.assertEqual(len(both.instructions), 3)
        self.assertEqual([len(e) for e in both.episodes], [5, 7])
        self.assertResultsClose(list(both.episodes[0]),
                                self.client.score_episode(fx.MODEL, [named(s) for s in one]))
        self.assertResultsClose(list(both.episodes[1]),
                                self.client.score_episode(fx.MODEL, [named(s) for s in two]))

    def test_infer_subtask_matches_the_stream_at_the_last_step(self):
        episode = random_episode(4, seed=13)
        streamed = stream(self.client, episode)
        got = self.client.infer_subtask(fx.MODEL, [named(s) for s in episode])
        self.assertEqual(got.model_version, 1)
        self.assertEqual(got.subtask, streamed[-1].subtask)
        self.assertEqual(got.subtask_instruction, got.instructions[got.subtask])
        self.assertAlmostEqual(got.raw_reward, streamed[-1].raw_reward, delta=1e-5)
        for a, b in zip(got.similarity, streamed[-1].similarity):
            self.assertAlmostEqual(a, b, delta=1e-5)


class ErrorTest(ClientTestCase):
    def test_unknown_model_or_version_is_not_found(self):
        steps = [named(s) for s in random_episode(1, seed=20)]
        e = self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.session, "nope")
        self.assertIn("nope", e.message)
        self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.session, fx.MODEL, version=7)
        self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.get_model, "nope")
        self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.score_episode, "nope", steps)
        self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.infer_subtask, "nope", steps)
        self.assertCode(grpc.StatusCode.NOT_FOUND, self.client.session, fx.MODEL,
                        task="no_such_task")

    def test_bad_requests_are_invalid_argument(self):
        self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, self.client.session, fx.MODEL,
                        label="beta")  # no such label (server)
        self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, self.client.session, fx.MODEL,
                        label="stable", version=1)  # client
        self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, self.client.session, fx.MODEL,
                        cameras=["front", "top"])  # server

    def test_wrong_frame_size_is_invalid_argument_and_the_step_is_not_consumed(self):
        small = random_episode(1, seed=21, size=20)[0]
        good = random_episode(1, seed=22)[0]
        with self.client.session(fx.MODEL) as session:
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step, named(small))
            self.assertIn("20x20", e.message)
            self.assertIn(f"{fx.FRAME_SIZE}x{fx.FRAME_SIZE}", e.message)
            self.assertIn("resize=True", e.message)
            self.assertEqual(e.step_index, 0)
            self.assertEqual(session.next_step_index, 0)
            self.assertEqual(session.step(named(good)).step_index, 0)
        # Without the session's frame size the server checks (and names the step).
        e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, self.client.score_episode, fx.MODEL,
                            [named(good), named(small)])
        self.assertIn("step 1", e.message)
        self.assertIn(f"expects {fx.FRAME_SIZE}x{fx.FRAME_SIZE}", e.message)

    def test_a_frame_the_server_refuses_is_an_in_stream_error(self):
        good = random_episode(2, seed=23)
        with self.client.session(fx.MODEL) as session:
            session.step(named(good[0]))
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step,
                                {"front": b"not a png", "wrist": good[1][1]})
            self.assertEqual(e.step_index, 1)
            # The stream stayed open and step 1 was not consumed.
            self.assertEqual(session.step(named(good[1])).step_index, 1)

    def test_the_client_refuses_frames_in_a_wrong_form(self):
        frame = random_episode(1, seed=24)[0]
        with self.client.session(fx.MODEL) as session:
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step, {"front": frame[0]})
            self.assertIn("missing camera(s) 'wrist'", e.message)
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step, frame[0])
            self.assertIn("1 frame(s) for 2 camera(s)", e.message)
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step,
                                {c: f.astype(np.float32) for c, f in named(frame).items()})
            self.assertIn("uint8", e.message)
            e = self.assertCode(grpc.StatusCode.INVALID_ARGUMENT, session.step,
                                {c: f[:, :, :1] for c, f in named(frame).items()})
            self.assertIn("(height, width, 3)", e.message)
            self.assertEqual(session.step(named(frame)).step_index, 0)

    def test_resize_on_request(self):
        big = random_episode(3, seed=25, size=2 * fx.FRAME_SIZE)
        shrunk = np.stack([[reds_client.resize_frame(f, fx.FRAME_SIZE) for f in step]
                           for step in big])
        # Area resizing of an exact 2x shrink is the mean of each 2x2 block.
        blocks = big[0, 0].reshape(fx.FRAME_SIZE, 2, fx.FRAME_SIZE, 2, 3).astype(np.float64)
        np.testing.assert_allclose(shrunk[0, 0], np.rint(blocks.mean(axis=(1, 3))), atol=1)
        want = stream(self.client, shrunk)
        self.assertResultsClose(stream(self.client, big, resize=True), want)
        self.assertResultsClose(
            self.client.score_episode(fx.MODEL, [named(s) for s in big], resize=True), want)
        nearest = stream(self.client, big, resize="nearest")
        self.assertEqual(len(nearest), 3)
        self.assertEqual(reds_client.resize_frame(big[0, 0], fx.FRAME_SIZE, "nearest").shape,
                         (fx.FRAME_SIZE, fx.FRAME_SIZE, 3))


class SecurityTest(unittest.TestCase):
    """The "secure" server: TLS (a private CA) and a token file with one score token."""

    def client(self, token=None, tls_ca=None):
        client = reds_client.Client(_servers["secure"].address, token=token,
                                    tls_ca=_certs["ca"] if tls_ca is None else tls_ca, deadline=10)
        self.addCleanup(client.close)
        return client

    def test_no_or_unknown_token_is_unauthenticated(self):
        for token in (None, "wrong-token"):
            with self.subTest(token=token):
                client = self.client(token=token)
                for call in (client.list_models, lambda: client.session(fx.MODEL)):
                    with self.assertRaises(reds_client.RedsError) as ctx:
                        call()
                    self.assertEqual(ctx.exception.code, grpc.StatusCode.UNAUTHENTICATED,
                                     str(ctx.exception))

    def test_a_score_token_lists_models_and_scores(self):
        client = self.client(token=_token)
        self.assertEqual([m.name for m in client.list_models()], [fx.MODEL])
        episode = random_episode(3, seed=30)
        results = stream(client, episode)
        self.assertEqual([r.step_index for r in results], [0, 1, 2])
        self.assertEqual(len(client.score_episode(fx.MODEL, list(episode))), 3)

    def test_tls_to_a_list_of_replicas_checks_their_common_host(self):
        address = _servers["secure"].address
        client = reds_client.Client([address, address], token=_token, tls_ca=_certs["ca"])
        self.addCleanup(client.close)
        self.assertEqual([m.name for m in client.list_models()], [fx.MODEL])
        with self.assertRaisesRegex(ValueError, "needs tls_server_name"):
            reds_client.Client(["127.0.0.1:1", "127.0.0.2:1"], tls_ca=_certs["ca"])

    def test_a_plain_text_client_cannot_reach_a_tls_server(self):
        client = reds_client.Client(_servers["secure"].address, token=_token, deadline=5)
        self.addCleanup(client.close)
        with self.assertRaises(reds_client.RedsError) as ctx:
            client.list_models()
        self.assertEqual(ctx.exception.code, grpc.StatusCode.UNAVAILABLE, str(ctx.exception))


def warm_up(client: reds_client.Client, servers) -> None:
    """Unary calls until round_robin has reached every replica (each
    subchannel connected), so the next picks alternate."""
    key = 'reds_requests_total{method="ListModels"}'
    for _ in range(100):
        client.list_models()
        if all(s.metric(key) > 0 for s in servers):
            return
    raise AssertionError("round_robin never reached every replica")


class ReplicaTest(unittest.TestCase):
    def test_channel_target_of_address_lists(self):
        self.assertEqual(reds_client.channel_target("127.0.0.1:1"), "127.0.0.1:1")
        self.assertEqual(reds_client.channel_target(["127.0.0.1:1", "127.0.0.2:2"]),
                         "ipv4:127.0.0.1:1,127.0.0.2:2")
        self.assertEqual(reds_client.channel_target("127.0.0.1:1,localhost:2"),
                         "ipv4:127.0.0.1:1,127.0.0.1:2")
        self.assertEqual(reds_client.channel_target(["[::1]:1", "[::1]:2"]), "ipv6:[::1]:1,[::1]:2")
        self.assertEqual(reds_client.channel_target("dns:///reds.internal:50051"),
                         "dns:///reds.internal:50051")
        with self.assertRaises(ValueError):
            reds_client.channel_target(["127.0.0.1:1", "[::1]:2"])
        with self.assertRaises(ValueError):
            reds_client.channel_target(["127.0.0.1", "127.0.0.1:2"])

    def test_round_robin_spreads_sessions_over_replicas(self):
        a, b = _servers["a"], _servers["b"]
        client = reds_client.Client([a.address, b.address], load_balancing="round_robin")
        self.addCleanup(client.close)
        self.assertEqual(client.load_balancing, "round_robin")
        warm_up(client, (a, b))
        before = [s.metric("reds_sessions_total") for s in (a, b)]
        frame = named(random_episode(1, seed=40)[0])
        for _ in range(8):
            with client.session(fx.MODEL) as session:
                self.assertEqual(session.step(frame).step_index, 0)
        spread = [s.metric("reds_sessions_total") - b0 for s, b0 in zip((a, b), before)]
        self.assertEqual(sum(spread), 8, spread)
        # round_robin alternates (4 and 4) while both subchannels stay ready.
        self.assertGreaterEqual(min(spread), 3, f"sessions per replica: {spread}")

    def test_a_session_on_a_killed_replica_reopens_on_the_other(self):
        c, d = _servers["c"], _servers["d"]
        client = reds_client.Client([c.address, d.address], deadline=10)  # round_robin by default
        self.addCleanup(client.close)
        warm_up(client, (c, d))
        episode = random_episode(4, seed=41)
        sessions = [client.session(fx.MODEL) for _ in range(2)]
        for s in sessions:
            self.addCleanup(s.cancel)
            for t in range(2):
                self.assertEqual(s.step(named(episode[t])).step_index, t)
        self.assertEqual([s.metric("reds_active_sessions") for s in (c, d)], [1, 1])

        c.kill()
        results = [s.step(named(episode[2])) for s in sessions]
        restarted = [r.episode_restarted for r in results]
        self.assertEqual(sorted(restarted), [False, True], results)
        moved = sessions[restarted.index(True)]
        stayed = sessions[restarted.index(False)]
        self.assertEqual(results[restarted.index(True)].step_index, 0)  # a new episode
        self.assertEqual(results[restarted.index(False)].step_index, 2)
        self.assertEqual(moved.reopen_count, 1)
        self.assertEqual(stayed.reopen_count, 0)
        self.assertEqual(d.wait_metric("reds_active_sessions", 2), 2)
        # The reopened session goes on normally.
        after = moved.step(named(episode[3]))
        self.assertEqual((after.step_index, after.episode_restarted), (1, False))
        for s in sessions:
            s.close()


class _FakeRewardService(reward_pb2_grpc.RewardServiceServicer):
    """A scripted Score stream for what a real server does not do on demand:
    "hang" never answers a step; "drop" ends a stream with UNAVAILABLE at its
    first step while `drops` > 0 (and refuses new streams with UNAVAILABLE
    while `refuse` > 0); "overload" refuses the first step of a stream for
    load (in-stream RESOURCE_EXHAUSTED with a retry estimate of 250 ms);
    otherwise each step is answered."""

    def __init__(self, mode: str, drops: int = 0, refuse: int = 0, overloads: int = 1):
        self.mode, self.drops, self.refuse, self.overloads = mode, drops, refuse, overloads
        self.starts = []  # every SessionStart received
        self.steps_received = 0
        self._lock = threading.Lock()

    def Score(self, request_iterator, context):
        for request in request_iterator:
            kind = request.WhichOneof("kind")
            if kind == "start":
                with self._lock:
                    self.starts.append(request.start)
                    n = len(self.starts)
                    refuse = self.refuse > 0
                    self.refuse -= int(refuse)
                if refuse:
                    context.abort(grpc.StatusCode.UNAVAILABLE, "draining")
                yield reward_pb2.ScoreResponse(started=reward_pb2.SessionStarted(
                    model_name="fake", model_version=n, cameras=["front"],
                    instructions=["reach", "push"], frame_size=8, window=4, session_id=f"f{n}"))
            elif kind == "step":
                with self._lock:
                    self.steps_received += 1
                if self.mode == "hang":
                    while context.is_active():
                        time.sleep(0.01)
                    return
                with self._lock:
                    drop = self.drops > 0
                    self.drops -= int(drop)
                if drop:
                    context.abort(grpc.StatusCode.UNAVAILABLE, "server going away")
                with self._lock:
                    overload = self.mode == "overload" and self.overloads > 0
                    self.overloads -= int(overload)
                if overload:
                    yield reward_pb2.ScoreResponse(error=reward_pb2.StreamError(
                        code=grpc.StatusCode.RESOURCE_EXHAUSTED.value[0],
                        message="server overloaded", step_index=request.step.step_index,
                        retry_after_ms=250))
                    continue
                yield reward_pb2.ScoreResponse(step=reward_pb2.StepResult(
                    step_index=request.step.step_index, reward=0.5, model_version=len(self.starts),
                    subtask_instruction="reach"))


class FakeServerTest(unittest.TestCase):
    """Deadlines and reopening against a scripted in-process gRPC server (the
    real-server behaviour is tested above; this covers what it cannot be
    made to do: never answer, or refuse on purpose)."""

    def serve(self, service: _FakeRewardService) -> reds_client.Client:
        server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        reward_pb2_grpc.add_RewardServiceServicer_to_server(service, server)
        port = server.add_insecure_port("127.0.0.1:0")
        server.start()
        self.addCleanup(server.stop, None)
        client = reds_client.Client(f"127.0.0.1:{port}", deadline=5)
        self.addCleanup(client.close)
        return client

    def test_a_step_without_a_reply_in_time_is_deadline_exceeded(self):
        session = self.serve(_FakeRewardService("hang")).session("fake", deadline=0.3)
        frame = np.zeros((8, 8, 3), np.uint8)
        began = time.monotonic()
        with self.assertRaises(reds_client.RedsError) as ctx:
            session.step(frame)
        self.assertEqual(ctx.exception.code, grpc.StatusCode.DEADLINE_EXCEEDED)
        self.assertIn("step 0", ctx.exception.message)
        self.assertLess(time.monotonic() - began, 3.0)
        # The stream was cancelled: the session is over, with the same code.
        with self.assertRaises(reds_client.RedsError) as ctx:
            session.step(frame)
        self.assertEqual(ctx.exception.code, grpc.StatusCode.DEADLINE_EXCEEDED)
        self.assertIn("open a new one", ctx.exception.message)

    def test_a_step_refused_for_load_carries_the_retry_estimate_and_is_not_consumed(self):
        session = self.serve(_FakeRewardService("overload")).session("fake")
        frame = np.zeros((8, 8, 3), np.uint8)
        with self.assertRaises(reds_client.RedsError) as ctx:
            session.step(frame)
        self.assertEqual(ctx.exception.code, grpc.StatusCode.RESOURCE_EXHAUSTED)
        self.assertAlmostEqual(ctx.exception.retry_after, 0.25)
        self.assertEqual(ctx.exception.step_index, 0)
        again = session.step(frame)
        self.assertEqual(again.step_index, 0)

    def test_with_back_off_nothing_is_sent_until_the_doubling_estimate_has_passed(self):
        service = _FakeRewardService("overload", overloads=2)  # refuses twice, 0.25 s each
        session = self.serve(service).session("fake", back_off=True, max_back_off=2.0)
        frame = np.zeros((8, 8, 3), np.uint8)

        def step_when_allowed():
            """Polls step() through the local refusals; returns what the
            server answered (a result or its RedsError) and the time waited."""
            began = time.monotonic()
            while True:
                try:
                    return session.step(frame), time.monotonic() - began
                except reds_client.RedsError as e:
                    if "backing off" not in e.message:
                        return e, time.monotonic() - began
                    self.assertEqual(e.code, grpc.StatusCode.RESOURCE_EXHAUSTED)
                    self.assertEqual(e.step_index, 0)
                    self.assertGreater(e.retry_after, 0)
                    time.sleep(0.01)

        first, _ = step_when_allowed()
        self.assertIsInstance(first, reds_client.RedsError)
        self.assertEqual(first.code, grpc.StatusCode.RESOURCE_EXHAUSTED)
        self.assertEqual(service.steps_received, 1)
        # Right after the refusal the session refuses locally, sending nothing.
        with self.assertRaises(reds_client.RedsError) as ctx:
            session.step(frame)
        self.assertIn("backing off", ctx.exception.message)
        self.assertEqual(service.steps_received, 1)
        second, waited_first = step_when_allowed()  # sent after 0.25 s (+-25 %), refused again
        self.assertIsInstance(second, reds_client.RedsError)
        self.assertEqual(service.steps_received, 2)
        self.assertGreaterEqual(waited_first, 0.25 * 0.75)
        scored, waited_second = step_when_allowed()  # the second refusal in a row: 0.5 s
        self.assertEqual(scored.step_index, 0)
        self.assertEqual(service.steps_received, 3)
        self.assertGreaterEqual(waited_second, 0.5 * 0.75)
        # A scored step ends the run of refusals: the next step is sent at once.
        self.assertEqual(session.step(frame).step_index, 1)
        self.assertEqual(service.steps_received, 4)

    def test_back_off_needs_a_positive_cap(self):
        client = self.serve(_FakeRewardService("overload"))
        with self.assertRaises(reds_client.RedsError) as ctx:
            client.session("fake", back_off=True, max_back_off=0)
        self.assertEqual(ctx.exception.code, grpc.StatusCode.INVALID_ARGUMENT)

    def test_an_unavailable_stream_reopens_with_the_same_session_start(self):
        service = _FakeRewardService("drop", drops=1)
        client = self.serve(service)
        session = client.session("fake", label="stable", cameras=["front"], task="push_task",
                                 monotonic=True, routing_key="robot-7")
        frame = np.zeros((8, 8, 3), np.uint8)
        first = session.step(frame)  # the stream dies at this step; reopened, sent again
        self.assertTrue(first.episode_restarted)
        self.assertEqual((first.step_index, first.model_version), (0, 2))
        self.assertEqual(len(service.starts), 2)
        self.assertEqual(service.starts[0], service.starts[1])
        self.assertEqual(service.starts[1].model.label, "stable")
        self.assertEqual(list(service.starts[1].cameras), ["front"])
        self.assertEqual(service.starts[1].routing_key, "robot-7")
        second = session.step(frame)
        self.assertEqual((second.step_index, second.episode_restarted), (1, False))
        session.close()

    def test_a_failed_reopen_raises_unavailable_and_the_next_step_tries_again(self):
        service = _FakeRewardService("drop", drops=1, refuse=0)
        client = self.serve(service)
        session = client.session("fake", reopen_attempts=3)
        service.refuse = 3  # every reopen attempt of the next step is refused
        frame = np.zeros((8, 8, 3), np.uint8)
        with self.assertRaises(reds_client.RedsError) as ctx:
            session.step(frame)
        self.assertEqual(ctx.exception.code, grpc.StatusCode.UNAVAILABLE)
        self.assertEqual(len(service.starts), 1 + 3)
        result = session.step(frame)  # the server is back
        self.assertTrue(result.episode_restarted)
        self.assertEqual(result.step_index, 0)
        self.assertEqual(session.reopen_count, 1)
        session.close()


if __name__ == "__main__":
    unittest.main()
