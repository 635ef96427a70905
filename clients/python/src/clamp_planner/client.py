"""`PlannerClient`: a thin, typed wrapper over the generated gRPC stub."""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import TypeVar, Union

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from numpy.typing import ArrayLike

from clamp_planner import convert
from clamp_planner._proto.clamp.v1 import planner_pb2_grpc
from clamp_planner.errors import PlannerError
from clamp_planner.options import LinkModel, Method
from clamp_planner.results import Connectivity, Plan
from clamp_planner.team import Team, Workspace

SERVICE_NAME = "clamp.v1.PlannerService"

_Response = TypeVar("_Response")

Pem = Union[bytes, str, "os.PathLike[str]"]
"""PEM material: the bytes themselves, or the path of a file holding them."""


def _pem(source: Pem | None) -> bytes | None:
    if source is None or isinstance(source, bytes):
        return source
    return Path(source).read_bytes()


def tls_credentials(
    ca: Pem | None = None,
    cert: Pem | None = None,
    key: Pem | None = None,
) -> grpc.ChannelCredentials:
    """TLS channel credentials: `ca` the CA bundle that signed the server's certificate (None:
    gRPC's built-in roots), `cert` and `key` the client's certificate chain and private key for
    mutual TLS (both or neither). Each is PEM bytes or a file's path."""
    if (cert is None) != (key is None):
        raise ValueError("tls_cert and tls_key go together (mutual TLS needs both)")
    return grpc.ssl_channel_credentials(
        root_certificates=_pem(ca),
        private_key=_pem(key),
        certificate_chain=_pem(cert),
    )


class PlannerClient:
    """A connection to a clamp-planner server.

    >>> with PlannerClient("127.0.0.1:50051", timeout=5.0) as client:  # doctest: +SKIP
    ...     client.health()
    'SERVING'

    TLS: `tls_ca` (the CA that signed the server's certificate), `tls_cert` and `tls_key` (the
    client's certificate for mutual TLS), each PEM bytes or a file's path, and `tls_server_name`
    (the name to check the server's certificate against when it is not the target's host); or
    ready `credentials`, not both.

    Every call has a deadline: `timeout` seconds (the call's own `timeout=` overrides it). A call
    that fails with UNAVAILABLE (server not up yet, connection reset) is retried with exponential
    backoff (`initial_backoff * 2**i`, capped at `max_backoff`, with jitter) up to `max_attempts`
    attempts in all, never past the call's deadline. Every other failure raises `PlannerError`
    at once, with the status code and the server's message.
    """

    def __init__(
        self,
        target: str,
        *,
        timeout: float = 10.0,
        credentials: grpc.ChannelCredentials | None = None,
        tls_ca: Pem | None = None,
        tls_cert: Pem | None = None,
        tls_key: Pem | None = None,
        tls_server_name: str | None = None,
        max_attempts: int = 4,
        initial_backoff: float = 0.1,
        max_backoff: float = 2.0,
        options: list[tuple[str, object]] | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if timeout <= 0:
            raise ValueError("timeout must be > 0 seconds")
        if max_attempts < 1:
            raise ValueError("max_attempts must be >= 1")
        self.target = target
        self.timeout = timeout
        self.max_attempts = max_attempts
        self.initial_backoff = initial_backoff
        self.max_backoff = max_backoff
        self._sleep = sleep
        self._jitter = random.Random(0x5EED)
        channel_options = list(options or [])
        tls = any(v is not None for v in (tls_ca, tls_cert, tls_key, tls_server_name))
        if tls:
            if credentials is not None:
                raise ValueError("give credentials or tls_* options, not both")
            credentials = tls_credentials(tls_ca, tls_cert, tls_key)
        if tls_server_name is not None:
            if credentials is None:
                raise ValueError("tls_server_name needs TLS")
            channel_options.append(("grpc.ssl_target_name_override", tls_server_name))
        if credentials is None:
            self._channel = grpc.insecure_channel(target, options=channel_options)
        else:
            self._channel = grpc.secure_channel(target, credentials, options=channel_options)
        self._stub = planner_pb2_grpc.PlannerServiceStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    # -- lifecycle ---------------------------------------------------------------------------

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> PlannerClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # -- RPCs --------------------------------------------------------------------------------

    def predict_connectivity(
        self,
        *,
        mean_a: ArrayLike,
        mean_b: ArrayLike,
        range: ArrayLike,
        covariance_a: ArrayLike | None = None,
        covariance_b: ArrayLike | None = None,
        control_a: ArrayLike | None = None,
        control_b: ArrayLike | None = None,
        motion_noise_a: ArrayLike | None = None,
        motion_noise_b: ArrayLike | None = None,
        cross_covariance: ArrayLike | None = None,
        method: Method | str = Method.EXACT,
        degree: int = 0,
        samples: int = 0,
        seed: int = 0,
        columnar: bool = False,
        workspace: Workspace | None = None,
        link_model: LinkModel | str = LinkModel.DISK,
        timeout: float | None = None,
    ) -> Connectivity:
        """P(|p_a - p_b| <= range) after the move, for one link or k links at once.

        Each array argument is one value for every link (a 2-vector, a 2x2 matrix, a scalar
        range) or one per link (shape (k, 2), (k, 2, 2), (k,)). Omitted covariances, controls
        and motion noises are zero (an anchor that does not move). `cross_covariance` is
        Cov(a, b) before the move; None means independent. `degree` (PAPER, SERIES; 0 means
        150), `samples` (MONTE_CARLO; 0 means 1000) and `seed` are passed through.
        `columnar` sends the links as packed columns (`LinkColumns`), several times cheaper
        to encode and decode for big batches; the answer is the same except that it carries
        no raw series values (`raw_series` is all None). Under `LinkModel.LINE_OF_SIGHT` a
        link also needs the segment between the two positions to miss `workspace`'s obstacles.
        """
        request = convert.connectivity_request(
            mean_a=mean_a,
            mean_b=mean_b,
            covariance_a=covariance_a,
            covariance_b=covariance_b,
            control_a=control_a,
            control_b=control_b,
            motion_noise_a=motion_noise_a,
            motion_noise_b=motion_noise_b,
            range=range,
            cross_covariance=cross_covariance,
            method=method,
            degree=degree,
            samples=samples,
            seed=seed,
            columnar=columnar,
            workspace_=workspace,
            link_model=link_model,
        )
        response = self._call("PredictConnectivity", self._stub.PredictConnectivity, request, timeout)
        return convert.connectivity_from_proto(response)

    def plan_followers(self, team: Team, *, timeout: float | None = None) -> Plan:
        """The followers' next move for `team` (OS-MDP, eq. 20, or the A-optimality baseline),
        looking `team.horizon` steps ahead when it is above 1."""
        request = convert.plan_request(team)
        response = self._call("PlanFollowers", self._stub.PlanFollowers, request, timeout)
        return convert.plan_from_proto(response)

    def health(self, service: str = "", *, timeout: float | None = None) -> str:
        """The grpc.health.v1 status name of `service` ("" is the whole server), e.g. "SERVING"."""
        request = health_pb2.HealthCheckRequest(service=service)
        response = self._call("Health.Check", self._health.Check, request, timeout)
        return str(health_pb2.HealthCheckResponse.ServingStatus.Name(response.status))

    def wait_until_serving(self, service: str = "", *, timeout: float = 10.0, poll: float = 0.05) -> None:
        """Polls `health()` until SERVING; raises PlannerError (the last failure) after `timeout`."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                if self.health(service, timeout=max(min(remaining, 1.0), 0.01)) == "SERVING":
                    return
                last = PlannerError("Health.Check", grpc.StatusCode.UNAVAILABLE, "not SERVING yet")
            except PlannerError as error:
                last = error
            if time.monotonic() + poll >= deadline:
                raise last
            time.sleep(poll)

    # -- retry and errors --------------------------------------------------------------------

    def _call(
        self,
        method: str,
        rpc: Callable[..., _Response],
        request: object,
        timeout: float | None,
    ) -> _Response:
        budget = self.timeout if timeout is None else timeout
        if budget <= 0:
            raise ValueError("timeout must be > 0 seconds")
        deadline = time.monotonic() + budget
        attempt = 0
        while True:
            attempt += 1
            remaining = deadline - time.monotonic()
            try:
                return rpc(request, timeout=max(remaining, 0.0))
            except grpc.RpcError as error:
                failure = PlannerError.from_rpc_error(method, error, attempt)
            if failure.code != grpc.StatusCode.UNAVAILABLE or attempt >= self.max_attempts:
                raise failure
            backoff = min(self.initial_backoff * 2 ** (attempt - 1), self.max_backoff)
            backoff *= 0.5 + 0.5 * self._jitter.random()  # spread retries of many clients
            if time.monotonic() + backoff >= deadline:
                raise failure
            self._sleep(backoff)


