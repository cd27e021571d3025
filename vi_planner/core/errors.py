"""The small exception tree of vi_planner.

Every error the library raises on purpose is a :class:`PlanningError`; each leaf also
subclasses the built-in that a caller would naturally catch.
"""


class PlanningError(Exception):
    """Base class of every error vi_planner raises on purpose."""


class InvalidSystem(PlanningError, ValueError):
    """A mechanical system description is inconsistent (dimensions, rank, names)."""


class InvalidRequest(PlanningError, ValueError):
    """A planning request breaks a rule; the message names the field and the rule.

    ``field`` is the offending input (e.g. ``"start.v"``, ``"steps"``) so that callers
    (the ROS node, the CLI) can report it without parsing the message.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class SolverFailed(PlanningError, RuntimeError):
    """Raised only by APIs that cannot return a result object (e.g. the discrete flow)."""


class SingularFlow(SolverFailed):
    """The regularity matrix (9) of the discrete flow is singular at the current point."""
