"""Helpers of the Python client tests: a tiny trained model, real reds-server
processes on 127.0.0.1 and their /metrics. Not thread-safe (test fixtures).

Binaries come from $REDS_BIN (build/model/reds) and $REDS_SERVER_BIN
(build/server/reds-server); CTest sets both (client/python/CMakeLists.txt).
The model: `reds synth` (3 procedural synthetic_push episodes, two cameras,
32 x 32) and `reds train` for 2 steps of a tiny network: under a second.
"""

import os
import re
import signal
import subprocess
import time
import urllib.request
from typing import Dict, List, Optional, Sequence

_ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
REDS_BIN = os.environ.get("REDS_BIN", os.path.join(_ROOT, "build", "model", "reds"))
SERVER_BIN = os.environ.get("REDS_SERVER_BIN",
                            os.path.join(_ROOT, "build", "server", "reds-server"))

MODEL = "push"
FRAME_SIZE = 32
CAMERAS = ("front", "wrist")
_LISTENING = re.compile(rb"listening on [^\s]+:(\d+), metrics on port (\d+)")


def _run(args: Sequence[str], what: str) -> str:
    proc = subprocess.run(list(args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed ({proc.returncode}): {' '.join(args)}\n"
                           f"{proc.stdout.decode(errors='replace')[-3000:]}")
    return proc.stdout.decode(errors="replace")


def make_model(root: str) -> Dict[str, str]:
    """Writes a dataset root/data and a model repository root/models with
    model "push" version 1; returns {"data": ..., "repository": ...}."""
    data = os.path.join(root, "data")
    repository = os.path.join(root, "models")
    _run([REDS_BIN, "synth", "--out", data, "--episodes", "3", "--size", str(FRAME_SIZE),
          "--seed", "1", "--two_cameras"], "reds synth")
    _run([REDS_BIN, "train", "--data", data, "--out", os.path.join(repository, MODEL, "1"),
          "--preset", "quick", "--steps", "2", "--batch", "4", "--epic_samples", "2",
          "--canonical_pool", "4", "--embed_dim", "32", "--layers", "1", "--heads", "2",
          "--conv_channels", "8,16", "--log_every", "2", "--eval_every", "2", "--threads", "1"],
         "reds train")
    return {"data": data, "repository": repository}


def hash_token(token: str) -> str:
    """The token file digest, as `reds-server --hash_token` prints it."""
    return _run([SERVER_BIN, "--hash_token", token], "reds-server --hash_token").strip()


def make_certificates(folder: str) -> Dict[str, str]:
    """A private CA and a server certificate for 127.0.0.1 (openssl, as
    scripts/lifecycle.sh makes them); returns {"ca", "cert", "key"} paths."""
    os.makedirs(folder, exist_ok=True)
    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    p = lambda name: os.path.join(folder, name)  # noqa: E731
    _run(["openssl", "req", "-x509", *key, "-keyout", p("ca.key"), "-out", p("ca.pem"),
          "-days", "2", "-subj", "/CN=reds-python-test-ca"], "openssl (CA)")
    _run(["openssl", "req", *key, "-keyout", p("server.key"), "-out", p("server.csr"),
          "-subj", "/CN=localhost"], "openssl (CSR)")
    with open(p("san.ext"), "w") as f:
        f.write("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    _run(["openssl", "x509", "-req", "-in", p("server.csr"), "-CA", p("ca.pem"),
          "-CAkey", p("ca.key"), "-CAcreateserial", "-out", p("server.pem"), "-days", "2",
          "-extfile", p("san.ext")], "openssl (sign)")
    return {"ca": p("ca.pem"), "cert": p("server.pem"), "key": p("server.key")}


class Server:
    """One reds-server process on 127.0.0.1 with ports of its own choosing
    (port 0; read back from its log line "listening on ..., metrics on port ...")."""

    def __init__(self, repository: str, log_path: str, extra_args: Sequence[str] = ()):
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            [SERVER_BIN, f"--repository={repository}", "--address=127.0.0.1:0",
             "--metrics_address=127.0.0.1:0", "--poll_interval=0", "--score_threads=1",
             "--unary_threads=1", "--grace_period=1s", *extra_args],
            stdout=self._log, stderr=subprocess.STDOUT)
        self.port: Optional[int] = None
        self.metrics_port: Optional[int] = None

    def wait_ready(self, timeout: float = 30.0) -> "Server":
        give_up = time.monotonic() + timeout
        while time.monotonic() < give_up:
            with open(self.log_path, "rb") as f:
                match = _LISTENING.search(f.read())
            if match:
                self.port, self.metrics_port = int(match.group(1)), int(match.group(2))
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise RuntimeError(f"reds-server did not start (exit {self.proc.poll()}):\n{self.log()}")

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def log(self) -> str:
        with open(self.log_path, "rb") as f:
            return f.read().decode(errors="replace")[-3000:]

    def metrics(self) -> Dict[str, float]:
        """/metrics as {"name{labels}": value}."""
        url = f"http://127.0.0.1:{self.metrics_port}/metrics"
        with urllib.request.urlopen(url, timeout=5) as r:
            text = r.read().decode()
        out = {}
        for line in text.splitlines():
            if line and not line.startswith("#"):
                key, _, value = line.rpartition(" ")
                out[key] = float(value)
        return out

    def metric(self, key: str) -> float:
        return self.metrics().get(key, 0.0)

    def wait_metric(self, key: str, want: float, timeout: float = 5.0) -> float:
        """Polls until metric `key` equals `want`; returns the last value seen."""
        give_up = time.monotonic() + timeout
        value = self.metric(key)
        while value != want and time.monotonic() < give_up:
            time.sleep(0.02)
            value = self.metric(key)
        return value

    def kill(self) -> None:
        """SIGKILL: the server vanishes without draining."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        self._log.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()


def start_servers(repository: str, folder: str, configs: Dict[str, List[str]]) -> Dict[str, Server]:
    """Starts one server per {name: extra args} at once and waits for all."""
    servers = {name: Server(repository, os.path.join(folder, f"server-{name}.log"), args)
               for name, args in configs.items()}
    try:
        for server in servers.values():
            server.wait_ready()
    except Exception:
        for server in servers.values():
            server.kill()
        raise
    return servers
