"""One exception hierarchy for the whole project.

Every error says what was wrong and what to check. Physics and I/O code raise these; the API layer maps them
onto HTTP status codes in a single handler, so nothing below `service.api` knows about HTTP.
"""

from __future__ import annotations

#: Characters of user input an error message echoes (escaped, see `short`): a 60k-character name is not repeated.
ECHO_CHARS = 48


def short(text: object, limit: int = ECHO_CHARS) -> str:
    """`text` escaped as repr does, cut to `limit` characters with its full length said when longer."""
    s = text if isinstance(text, str) else str(text)
    if len(s) <= limit:
        return repr(s)
    return f"{s[:limit]!r}... ({len(s)} characters)"


class WrenchError(Exception):
    """Base of every error this project raises on purpose."""

    #: HTTP status the API maps this error to (422 = the request's content is wrong).
    http_status: int = 422


class UnknownRobot(WrenchError):
    http_status = 404

    def __init__(self, robot: str, available: list[str]):
        self.robot = robot
        self.available = list(available)
        super().__init__(
            f"unknown robot {short(robot)}: use one of {', '.join(self.available)}, "
            "or a path to a robot description (.urdf with a .yaml beside it, or a DH .yaml)"
        )


class RobotDescriptionError(WrenchError):
    """A robot description file (DH YAML, URDF + sidecar YAML) is invalid."""

    def __init__(self, path: str, problem: str):
        self.path = path
        self.problem = problem
        super().__init__(f"robot description {path}: {problem}")


class JointCountMismatch(WrenchError):
    def __init__(self, what: str, expected: int, got: int):
        self.what = what
        self.expected = expected
        self.got = got
        super().__init__(f"{what}: expected {expected} joint values, got {got}; check the robot id and joint order")


class ShapeError(WrenchError):
    def __init__(self, what: str, expected: str, got: tuple[int, ...]):
        self.what = what
        self.expected = expected
        self.got = tuple(got)
        super().__init__(f"{what}: expected shape {expected}, got {self.got}")


class NonFiniteInput(WrenchError):
    def __init__(self, what: str, index: int | None = None):
        self.what = what
        self.index = index
        where = f" (first at sample {index})" if index is not None else ""
        super().__init__(f"{what} contains NaN or Inf{where}; drop or repair those samples before estimating")


class RecordingError(WrenchError):
    """A recording file is malformed: names the column and the problem."""

    def __init__(self, path: str, column: str | None, problem: str):
        self.path = path
        self.column = column
        self.problem = problem
        col = f" column {column!r}:" if column else ""
        super().__init__(f"recording {path}:{col} {problem}")


class EffectSpecError(WrenchError):
    """A simulator effect specification string or parameter is invalid."""

    def __init__(self, spec: str, problem: str):
        self.spec = spec
        self.problem = problem
        super().__init__(f"effect spec {spec!r}: {problem}")


class ImportError_(WrenchError):
    """Importing an external log (ROS bag) failed; named with a trailing underscore to keep the builtin."""

    def __init__(self, path: str, problem: str):
        self.path = path
        self.problem = problem
        super().__init__(f"import {path}: {problem}")
