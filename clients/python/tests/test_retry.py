"""UNAVAILABLE is retried with bounded exponential backoff; other codes are not; errors carry code and message."""

import socket

import grpc
import pytest

from clamp_planner import PlannerClient, PlannerError


class _FakeRpcError(grpc.RpcError):
    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details


def _client(**kwargs):
    sleeps = []
    client = PlannerClient("127.0.0.1:1", sleep=sleeps.append, **kwargs)
    return client, sleeps


def test_unavailable_is_retried_then_succeeds():
    client, sleeps = _client(max_attempts=4, initial_backoff=0.1)
    failures = [_FakeRpcError(grpc.StatusCode.UNAVAILABLE, "down")] * 2
    calls = []

    def rpc(request, timeout):
        calls.append(timeout)
        if failures:
            raise failures.pop()
        return "ok"

    assert client._call("X", rpc, None, None) == "ok"
    assert len(calls) == 3
    # Backoff doubles (with jitter in [0.5, 1] of the nominal value).
    assert 0.05 <= sleeps[0] <= 0.1 and 0.1 <= sleeps[1] <= 0.2
    client.close()


def test_unavailable_gives_up_after_max_attempts():
    client, sleeps = _client(max_attempts=3)

    def rpc(request, timeout):
        raise _FakeRpcError(grpc.StatusCode.UNAVAILABLE, "connection refused")

    with pytest.raises(PlannerError) as caught:
        client._call("PlanFollowers", rpc, None, None)
    assert caught.value.code is grpc.StatusCode.UNAVAILABLE
    assert caught.value.attempts == 3 and len(sleeps) == 2
    assert "connection refused" in str(caught.value)
    client.close()


def test_other_codes_are_not_retried():
    client, sleeps = _client()
    calls = []

    def rpc(request, timeout):
        calls.append(1)
        raise _FakeRpcError(grpc.StatusCode.INVALID_ARGUMENT, "robots[0].mean.x: not finite")

    with pytest.raises(PlannerError) as caught:
        client._call("PlanFollowers", rpc, None, None)
    assert len(calls) == 1 and not sleeps
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert caught.value.details == "robots[0].mean.x: not finite"
    client.close()


def test_retries_stop_at_the_deadline():
    client, sleeps = _client(max_attempts=10, initial_backoff=5.0, max_backoff=5.0, timeout=1.0)

    def rpc(request, timeout):
        assert 0 < timeout <= 1.0
        raise _FakeRpcError(grpc.StatusCode.UNAVAILABLE, "down")

    with pytest.raises(PlannerError) as caught:
        client._call("X", rpc, None, None)
    # A 2.5-5 s backoff would pass the 1 s deadline: no sleep, no second attempt.
    assert caught.value.attempts == 1 and not sleeps
    client.close()


def test_no_server_is_unavailable_after_retries():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Nothing listens on `port` now: a real gRPC channel fails with UNAVAILABLE.
    with PlannerClient(f"127.0.0.1:{port}", timeout=5.0, max_attempts=2, initial_backoff=0.01) as client:
        with pytest.raises(PlannerError) as caught:
            client.health()
    assert caught.value.code is grpc.StatusCode.UNAVAILABLE
    assert caught.value.attempts == 2
