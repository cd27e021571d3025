"""vi_planner.core: the solver library (no ROS dependency).

Typical use::

    from vi_planner.core import get_system, Planner, BoundaryState
    planner = Planner(get_system("particle"), steps=100)
    result = planner.solve(BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0.8]), horizon=2.0)
"""
from .errors import InvalidRequest, InvalidSystem, PlanningError, SingularFlow, SolverFailed
from .system import MechanicalSystem, make_system
from .systems import SYSTEMS, bicycle, get_system, list_systems, particle, unicycle

__all__ = [
    "PlanningError", "InvalidRequest", "InvalidSystem", "SolverFailed", "SingularFlow",
    "MechanicalSystem", "make_system", "SYSTEMS", "get_system", "list_systems",
    "particle", "unicycle", "bicycle",
]
from .discrete import DiscreteModel
from .result import BoundaryState, PlanResult
from .options import PlannerOptions
from .planner import Planner

__all__ += ["DiscreteModel", "BoundaryState", "PlanResult", "Planner", "PlannerOptions"]
from .flow import DiscreteFlow, discrete_momentum

__all__ += ["DiscreteFlow", "discrete_momentum"]
from .inequalities import (
    Circle,
    DistanceField,
    Footprint,
    Inequalities,
    InequalityStructure,
    PathConstraint,
    Polygon,
)

__all__ += ["Circle", "DistanceField", "Footprint", "Inequalities", "InequalityStructure", "PathConstraint",
            "Polygon"]
