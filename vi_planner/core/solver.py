"""The names ``vi_planner.core.solver`` offered, for code that imports them from here.

The planner lives in :mod:`.planner`, its options in :mod:`.options`; import from
those (or from :mod:`vi_planner.core`).
"""
from .options import METHODS, MIN_STEPS, PlannerOptions
from .planner import Planner

__all__ = ["METHODS", "MIN_STEPS", "Planner", "PlannerOptions"]
