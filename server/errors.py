"""The server's errors and the one place that maps them to gRPC status codes.

Each class is a kind of failure a client can act on (the KServe / Triton split):
    InvalidInputError       INVALID_ARGUMENT    the request is wrong; the message names the field
    NotReadyError           UNAVAILABLE         warming up or draining: retry (the SDK does)
    OverloadedError         RESOURCE_EXHAUSTED  every slot and queue place is taken: back off
    MessageRefusedError     RESOURCE_EXHAUSTED  grpc ended the call before its message was read
                                                (over the size limit; counted, grpc answers it)
    CancelledError          CANCELLED           the client cancelled; the detection stopped
    DeadlineExceededError   DEADLINE_EXCEEDED   the deadline passed queued or mid-detection
Anything else raised while serving is a bug: INTERNAL, whose message to the client is only
"internal error, request_id=..."; the log has the traceback under the same id (the client's
id made printable and cut to LOGGED_ID_CHARS: it is the client's text).
"""

from __future__ import annotations

import logging
import re
import uuid

import grpc

LOG = logging.getLogger("graspd.server")
LOGGED_ID_CHARS = 64  # a request id is the client's text: at most this much of it reaches a log line
_UNPRINTABLE = re.compile(r"[^\x21-\x7e]")  # anything but visible ASCII: newlines would forge log lines


class ServerError(Exception):
    """A failure with a status the client can act on; ``str(err)`` is sent to the client."""

    code = grpc.StatusCode.UNKNOWN


class InvalidInputError(ServerError):
    code = grpc.StatusCode.INVALID_ARGUMENT


class NotReadyError(ServerError):
    code = grpc.StatusCode.UNAVAILABLE


class OverloadedError(ServerError):
    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class MessageRefusedError(ServerError):
    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class CancelledError(ServerError):
    code = grpc.StatusCode.CANCELLED


class DeadlineExceededError(CancelledError):
    code = grpc.StatusCode.DEADLINE_EXCEEDED


def status_of(err: BaseException, rpc: str, request_id: str = "") -> tuple[grpc.StatusCode, str]:
    """(code, message for the client) of an exception raised while serving ``rpc``. Anything
    that is not a ServerError is logged with its traceback and answered as INTERNAL, naming
    only the request id (the client's, else a new one) that finds it in the log."""
    if isinstance(err, ServerError):
        return err.code, str(err)
    request_id = loggable_id(request_id) if request_id else uuid.uuid4().hex[:16]
    LOG.error("%s request_id=%s failed", rpc, request_id, exc_info=err)
    return grpc.StatusCode.INTERNAL, f"internal error, request_id={request_id}"


def loggable_id(request_id: str) -> str:
    """The client's request id as one bounded token: each character outside visible ASCII
    becomes "?", and an id longer than LOGGED_ID_CHARS is cut, saying how much was dropped."""
    shown = _UNPRINTABLE.sub("?", request_id[:LOGGED_ID_CHARS])
    dropped = len(request_id) - LOGGED_ID_CHARS
    return shown if dropped <= 0 else f"{shown}...(+{dropped} chars)"
