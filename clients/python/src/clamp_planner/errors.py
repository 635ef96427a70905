"""The one exception the client raises for a failed call."""

from __future__ import annotations

import grpc


class PlannerError(Exception):
    """A call failed: carries the gRPC status code and the server's (or gRPC's) message.

    `code` is a `grpc.StatusCode` (e.g. `INVALID_ARGUMENT` for a request the server rejected,
    `RESOURCE_EXHAUSTED` for one above a server limit such as `max_horizon`, `DEADLINE_EXCEEDED`
    when the call's timeout passed, `UNAVAILABLE` after the retries ran out). `details` is the
    server's message, which names the field or limit (e.g. `robots[0].controls: ...`).
    """

    def __init__(self, method: str, code: grpc.StatusCode, details: str, attempts: int = 1) -> None:
        super().__init__(f"{method}: {code.name}: {details}")
        self.method = method
        self.code = code
        self.details = details
        self.attempts = attempts

    @classmethod
    def from_rpc_error(cls, method: str, error: grpc.RpcError, attempts: int = 1) -> PlannerError:
        # Every RpcError raised by a unary call is also a grpc.Call with code()/details().
        code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
        details = error.details() if hasattr(error, "details") else str(error)
        return cls(method, code or grpc.StatusCode.UNKNOWN, details or "", attempts)
