"""Exceptions with the server's own words: its gRPC code, the REST error code (ErrorInfo.reason) and the paths of
the fields at fault (BadRequest), so that a caller can tell `coordinate_out_of_range` at `frames[3].agents[2].x`
from an overload without parsing messages."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import grpc
from google.rpc import error_details_pb2, status_pb2

_CODES = {c.value[0]: c for c in grpc.StatusCode}


@dataclass(frozen=True)
class Violation:
    """One field at fault: `field` is the REST `details[].path` (e.g. "frames[3].agents[2].x"), `description` its
    reason (e.g. "coordinate_out_of_range")."""

    field: str
    description: str


class PedcastError(Exception):
    """A call, a stream request or a session scene the server refused or could not answer.

    `code` is the gRPC status code, `reason` the REST error code the server sent as google.rpc.ErrorInfo (empty when
    it sent none: a transport failure), `message` the server's text, `violations` its google.rpc.BadRequest field
    violations, `retry_after` the google.rpc.RetryInfo delay in seconds (overloaded), `request_id` the stream
    request or `scene_id` the session scene it belongs to."""

    def __init__(self, code: grpc.StatusCode, message: str, *, reason: str = "", violations: tuple[Violation, ...] = (),
                 retry_after: float | None = None, request_id: str | None = None, scene_id: str | None = None,
                 status: status_pb2.Status | None = None) -> None:
        self.code = code
        self.message = message
        self.reason = reason
        self.violations = violations
        self.retry_after = retry_after
        self.request_id = request_id
        self.scene_id = scene_id
        self.status = status
        where = "".join(f" [{v.field}: {v.description}]" for v in violations)
        tag = f" ({reason})" if reason else ""
        of = f"{request_id}: " if request_id else (f"scene {scene_id}: " if scene_id else "")
        super().__init__(f"{of}{code.name}{tag}: {message}{where}")

    @classmethod
    def from_status(cls, status: status_pb2.Status, **kw: Any) -> PedcastError:
        """From a google.rpc.Status: a PredictStream answer's `error`, a SceneAnswer's `error`, or a call's
        grpc-status-details-bin trailer."""
        reason, violations, retry_after = "", [], None
        for any_ in status.details:
            if any_.Is(error_details_pb2.ErrorInfo.DESCRIPTOR):
                info = error_details_pb2.ErrorInfo()
                any_.Unpack(info)
                reason = info.reason
            elif any_.Is(error_details_pb2.BadRequest.DESCRIPTOR):
                bad = error_details_pb2.BadRequest()
                any_.Unpack(bad)
                violations += [Violation(v.field, v.description) for v in bad.field_violations]
            elif any_.Is(error_details_pb2.RetryInfo.DESCRIPTOR):
                ri = error_details_pb2.RetryInfo()
                any_.Unpack(ri)
                retry_after = ri.retry_delay.seconds + ri.retry_delay.nanos / 1e9
        code = _CODES.get(status.code, grpc.StatusCode.UNKNOWN)
        return cls(code, status.message, reason=reason, violations=tuple(violations), retry_after=retry_after, status=status, **kw)

    @classmethod
    def from_rpc_error(cls, err: grpc.RpcError, **kw: Any) -> PedcastError:
        """From a failed call: the status in its trailers when the server sent one, else its code and details."""
        for key, value in (err.trailing_metadata() or ()) if hasattr(err, "trailing_metadata") else ():
            if key == "grpc-status-details-bin":
                status = status_pb2.Status()
                status.ParseFromString(value)
                return cls.from_status(status, **kw)
        code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
        return cls(code, err.details() if hasattr(err, "details") else str(err), **kw)


class LostError(PedcastError):
    """Requests (or session forecasts) that got no answer within `retry_for` seconds, across every reconnect and
    resend: the server, or every replica behind the address, stayed unreachable. `lost` names them (request ids, or
    (scene_id, t0) pairs)."""

    def __init__(self, message: str, lost: list[Any] | None = None) -> None:
        super().__init__(grpc.StatusCode.UNAVAILABLE, message, reason="lost")
        self.lost = list(lost or [])


__all__ = ["PedcastError", "LostError", "Violation"]
