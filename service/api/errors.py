"""Errors the API layer itself detects (the rest come from below as `WrenchError`s with their own status)."""

from __future__ import annotations

import re

from service.errors import ECHO_CHARS, WrenchError, short


class BodyTooLarge(WrenchError):
    http_status = 413

    def __init__(self, limit: int):
        self.limit = limit
        super().__init__(f"request body larger than {limit} bytes; send a smaller batch or split it")


class InvalidJson(WrenchError):
    http_status = 400

    def __init__(self, problem: str):
        super().__init__(f"body is not valid JSON: {problem}")


class InvalidField(WrenchError):
    """A field has the wrong type (a string where numbers belong, an unknown key, a missing one)."""

    def __init__(self, field: str, problem: str):
        self.field = field
        shown = field if len(field) <= ECHO_CHARS and field.isprintable() else short(field)  # a client's key
        super().__init__(f"{shown}: {problem}")


class NestingTooDeep(WrenchError):
    """A body or frame nests arrays/objects deeper than WRENCH_MAX_JSON_DEPTH (refused before deep parsing)."""

    http_status = 400

    def __init__(self, limit: int):
        super().__init__(f"body nests arrays or objects deeper than {limit} levels; a request needs at most 3 "
                         "(WRENCH_MAX_JSON_DEPTH sets the limit)")


class StringTooLong(WrenchError):
    http_status = 422

    def __init__(self, what: str, length: int, limit: int):
        super().__init__(f"{what}: a string of {length} characters, longer than the limit of {limit} "
                         "(WRENCH_MAX_STRING_CHARS)")


class TooManyKeys(WrenchError):
    http_status = 422

    def __init__(self, n: int, limit: int):
        super().__init__(f"an object with {n} keys, more than the limit of {limit} (WRENCH_MAX_KEYS); send only "
                         "the documented fields")


class BatchTooLarge(WrenchError):
    http_status = 413

    def __init__(self, n: int, limit: int):
        super().__init__(f"batch of {n} samples is larger than the limit of {limit}; split it")


class JointOutOfLimits(WrenchError):
    def __init__(self, joint: str, index: int, value: float, low: float, high: float, sample: int | None):
        self.joint = joint
        where = "" if sample is None else f" (first at sample {sample})"
        super().__init__(
            f"q: joint {joint} (index {index}) is {value:.6g}, outside its limits [{low:.6g}, {high:.6g}]"
            f"{where}; the service refuses out-of-limit samples (joint_limit_policy=refuse)"
        )


class NotReady(WrenchError):
    http_status = 503

    def __init__(self, problem: str):
        super().__init__(problem)


class TooManySessions(WrenchError):
    http_status = 503

    def __init__(self, limit: int):
        super().__init__(f"the server already carries {limit} streaming sessions; retry later or on another replica")


class TooManyFromClient(WrenchError):
    http_status = 429

    def __init__(self, limit: int, client: str):
        super().__init__(f"client {client} already holds {limit} streaming sessions (the per-client cap, "
                         "WRENCH_MAX_SESSIONS_PER_CLIENT); close one or share a session")


class HelloTimeout(WrenchError):
    http_status = 408

    def __init__(self, seconds: float):
        super().__init__(f"no hello within {seconds:g} s of the connection; send the hello first "
                         "(WRENCH_HELLO_TIMEOUT_S sets the limit)")


class TokenOverPlaintext(WrenchError):
    """The registry token arrived over plaintext from a non-loopback client (it travelled in the clear)."""

    http_status = 403

    def __init__(self, client: str):
        super().__init__(f"the registry token came over plaintext HTTP from {client}: it travelled in the clear and "
                         "is refused; serve over TLS (WRENCH_TLS_CERTFILE, WRENCH_TLS_KEYFILE), or behind a "
                         "TLS-terminating proxy set WRENCH_ALLOW_PLAINTEXT_TOKEN=true; then rotate the token")


class ProtocolError(WrenchError):
    """A streaming message breaks the session protocol (hello missing, unknown message type)."""

    http_status = 400


def reason(exc: BaseException) -> str:
    """Short machine-readable reason of an error: the class name in snake case (NonFiniteInput -> non_finite_input)."""
    remote = getattr(exc, "reason_name", None)  # an error raised in a batch worker process keeps its reason
    if isinstance(remote, str):
        return remote
    name = type(exc).__name__.rstrip("_")
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()
