"""The typed errors of vi_planner.maps.

All are :class:`~vi_planner.core.errors.PlanningError` subclasses, so that callers that
already report planning errors report these too.
"""
from ..core.errors import InvalidRequest, PlanningError


class MapError(InvalidRequest):
    """A map (file, image or message fields) breaks a rule of its format.

    ``source`` is the file (or ``"occupancy grid"`` / ``"costmap"`` for message fields) and
    ``field`` the offending key (``"resolution"``, ``"origin"``, ``"image"``, ...).
    """

    def __init__(self, source: str, field: str, message: str):
        self.source = str(source)
        self.field = field
        self.reason = message
        shown = self.source if self.source.isprintable() else repr(self.source)  # (one line: a name ending in "\n")
        ValueError.__init__(self, f"{shown}: {field}: {message}")


class NoPath(PlanningError, RuntimeError):
    """The seed search found no collision-free connection between start and goal.

    ``status`` is ``"no path"`` (the node reports it as the plan status); ``reason`` is
    the human-readable explanation without the status prefix.
    """

    status = "no path"

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"no path: {reason}")


class SearchTimeLimit(PlanningError, TimeoutError):
    """The seed search ran out of the time it was given (``time_left``) before it found
    a path; ``status`` is ``"time limit"``, ``reason`` says how far it got."""

    status = "time limit"

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(f"time limit: {reason}")
