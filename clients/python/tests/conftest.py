"""Starts the real `clamp-planner serve` binary on a free port for the integration tests.

The binary is `$CLAMP_PLANNER_BIN`, else `<repo>/target/debug/clamp-planner` (built with
`cargo build` if missing). If that binary has no `serve` subcommand (the service not merged
yet) the server tests are skipped with that reason, unless `CLAMP_PLANNER_REQUIRE_SERVER=1`
(as `scripts/test` sets), which turns that into a failure.
"""

from __future__ import annotations

import os
import socket
import subprocess
import tempfile
import time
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


@pytest.fixture(scope="session")
def server_target():
    binary = _binary()
    probe = subprocess.run([str(binary), "serve", "--help"], capture_output=True, text=True)
    if probe.returncode != 0:
        reason = f"{binary} has no `serve` subcommand yet: {probe.stderr.strip()[:200]}"
        if os.environ.get("CLAMP_PLANNER_REQUIRE_SERVER") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    port = _free_port()
    target = f"127.0.0.1:{port}"
    log = tempfile.NamedTemporaryFile(prefix="clamp-planner-serve-", suffix=".log", delete=False)
    process = subprocess.Popen([str(binary), "serve", "--listen", target], stdout=log, stderr=subprocess.STDOUT)
    try:
        with PlannerClient(target, timeout=2.0) as client:
            deadline = time.monotonic() + 30.0
            while True:
                if process.poll() is not None:
                    raise RuntimeError(f"server exited with {process.returncode}: {Path(log.name).read_text()[-2000:]}")
                try:
                    client.wait_until_serving(timeout=1.0)
                    break
                except PlannerError:
                    if time.monotonic() > deadline:
                        raise
        yield target
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()


@pytest.fixture
def client(server_target):
    with PlannerClient(server_target, timeout=30.0) as c:
        yield c
