"""Starts the real `clamp-planner serve` binary on a free port for the integration tests.

The binary is `$CLAMP_PLANNER_BIN`, else `<repo>/target/debug/clamp-planner` (built with
`cargo build` if missing). If that binary has no `serve` subcommand (the service not merged
yet) the server tests are skipped with that reason, unless `CLAMP_PLANNER_REQUIRE_SERVER=1`
(as `scripts/test` sets), which turns that into a failure.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from clamp_planner import PlannerClient, PlannerError

REPO_ROOT = Path(__file__).resolve().parents[3]


def _binary() -> Path:
    configured = os.environ.get("CLAMP_PLANNER_BIN")
    if configured:
        return Path(configured)
    path = REPO_ROOT / "target" / "debug" / "clamp-planner"
    if not path.exists():
        subprocess.run(["cargo", "build", "--bin", "clamp-planner"], cwd=REPO_ROOT, check=True)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def running_server(*serve_args: str, metrics: bool = False, health_listen: bool = False) -> Iterator[RunningServer]:
    """`clamp-planner serve --listen 127.0.0.1:PORT SERVE_ARGS...` (with `metrics`, also
    `--metrics-addr` on another free port; with `health_listen`, `--health-listen` on another,
    where a TLS server is waited for) until SERVING, then yields it; on exit it is sent
    SIGTERM (and killed if it has not stopped 10 s later)."""
    binary = _binary()
    probe = subprocess.run([str(binary), "serve", "--help"], capture_output=True, text=True)
    if probe.returncode != 0:
        reason = f"{binary} has no `serve` subcommand yet: {probe.stderr.strip()[:200]}"
        if os.environ.get("CLAMP_PLANNER_REQUIRE_SERVER") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    target = f"127.0.0.1:{_free_port()}"
    log = tempfile.NamedTemporaryFile(prefix="clamp-planner-serve-", suffix=".log", delete=False)
    metrics_addr = f"127.0.0.1:{_free_port()}" if metrics else None
    health_target = f"127.0.0.1:{_free_port()}" if health_listen else None
    command = [str(binary), "serve", "--listen", target, *serve_args]
    if metrics_addr:
        command += ["--metrics-addr", metrics_addr]
    if health_target:
        command += ["--health-listen", health_target]
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    server = RunningServer(target, process, Path(log.name), metrics_addr, health_target)
    try:
        with PlannerClient(health_target or target, timeout=2.0) as client:
            deadline = time.monotonic() + 30.0
            while True:
                if process.poll() is not None:
                    raise RuntimeError(f"server exited with {process.returncode}: {server.log()}")
                try:
                    client.wait_until_serving(timeout=1.0)
                    break
                except PlannerError:
                    if time.monotonic() > deadline:
                        raise
        yield server
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()


@dataclasses.dataclass
class RunningServer:
    target: str
    process: subprocess.Popen[bytes]
    log_path: Path
    metrics_addr: str | None
    health_target: str | None = None

    def log(self) -> str:
        return self.log_path.read_text()[-2000:]

    def requests_total(self, rpc: str, code: str = "OK") -> int:
        """`clamp_requests_total` of a PlannerService RPC and code, from its /metrics."""
        assert self.metrics_addr, "started without metrics"
        with urllib.request.urlopen(f"http://{self.metrics_addr}/metrics", timeout=5) as page:
            text = page.read().decode()
        series = f'clamp_requests_total{{service="clamp.v1.PlannerService",rpc="{rpc}",code="{code}"}} '
        for line in text.splitlines():
            if line.startswith(series):
                return int(float(line[len(series) :]))
        return 0


@pytest.fixture
def start_server() -> Iterator[Callable[..., RunningServer]]:
    """Starts servers (`running_server`'s arguments) that stop when the test ends."""
    with contextlib.ExitStack() as servers:
        yield lambda *args, **kwargs: servers.enter_context(running_server(*args, **kwargs))


@pytest.fixture(scope="session")
def server_target():
    with running_server() as server:
        yield server.target


@pytest.fixture
def client(server_target):
    with PlannerClient(server_target, timeout=30.0) as c:
        yield c
