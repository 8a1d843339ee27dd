"""Domain errors of the reward service.

They carry a stable machine-readable ``code`` and a human message, and know nothing of HTTP:
the API layer owns the single table that maps each code onto a status. Everything the engine,
the models or the resolver refuse is raised as one of these, so callers (in-process or over the
wire) can tell *bad input* from *not ready* from *a bug*.

Tree::

    RewardServiceError
    ├── BadRequestError                code "bad_request"         (fix the request; no retry)
    │   ├── InvalidInputError          code "invalid_input"       (bad frames, options, words)
    │   │   ├── NotObjectCentricError  code "not_object_centric"  (instruction names no object)
    │   │   └── UnknownOptionError     code "unknown_option"      (kernel name etc.)
    │   └── PayloadTooLargeError       code "payload_too_large"
    ├── CheckpointError                code "checkpoint_error"    (missing/mis-shaped keys, md5)
    ├── WeightsFetchError              code "weights_fetch_failed"
    ├── OverloadedError                code "overloaded"
    ├── NotReadyError                  code "not_ready"
    └── InferenceError                 code "inference_failed"

The client (``reward_client``) has exception classes of the same names for the same codes with
the same roles: its ``NotObjectCentricError`` and ``PayloadTooLargeError`` are ``BadRequestError``
subclasses there too (a 4xx: fix the request, do not retry).
"""

from __future__ import annotations

from typing import Any


class RewardServiceError(Exception):
    """Base class: a failure with a stable ``code`` and optional structured ``details``."""

    code = "error"

    def __init__(self, message: str, *, details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.details = details or {}


class BadRequestError(RewardServiceError):
    """The request itself is refused (the service is fine): the caller must change it."""

    code = "bad_request"


class InvalidInputError(BadRequestError):
    """The caller sent something we cannot use (shape, dtype, empty batch, bad value)."""

    code = "invalid_input"


class NotObjectCentricError(InvalidInputError):
    """The instruction does not name an object to approach, so a focal reward would be noise."""

    code = "not_object_centric"


class UnknownOptionError(InvalidInputError):
    """An option has a value outside its documented set (e.g. an unknown kernel)."""

    code = "unknown_option"


class PayloadTooLargeError(BadRequestError):
    """A request exceeds a configured limit (frames, pixels, bytes)."""

    code = "payload_too_large"


class CheckpointError(RewardServiceError):
    """A checkpoint cannot be used: unreadable, wrong keys or shapes, or an unknown md5."""

    code = "checkpoint_error"


class WeightsFetchError(RewardServiceError):
    """Downloading the official weights failed (network, size or checksum)."""

    code = "weights_fetch_failed"


class OverloadedError(RewardServiceError):
    """The work queue is full; the caller should retry after ``retry_after_s``."""

    code = "overloaded"

    def __init__(self, message: str, *, retry_after_s: float, **kwargs: Any) -> None:
        super().__init__(message, **kwargs)
        self.retry_after_s = retry_after_s


class RateLimitedError(RewardServiceError):
    """A client's budget of new text encodings is spent (:mod:`reward_service.text.budget`);
    the caller should retry after ``retry_after_s``."""

    code = "rate_limited"

    def __init__(self, message: str, *, retry_after_s: float = 1.0, **kwargs: Any) -> None:
        super().__init__(message, **kwargs)
        self.retry_after_s = retry_after_s


class NotReadyError(RewardServiceError):
    """The model or the default vocabulary is still loading."""

    code = "not_ready"


class InferenceError(RewardServiceError):
    """The model failed on a batch (a bug or a device fault, not the caller's input)."""

    code = "inference_failed"


class ListenAddressError(RewardServiceError):
    """``serve`` cannot listen where it was told (a port or socket in use): found before the
    model loads, so the fix (another ``--port`` or ``--uds``) costs no load time."""

    code = "listen_address_unavailable"
