"""Constrained planning cases with an active inequality each, solved by the reference
IPOPT in test_inequalities.py: the common ground for comparing another solver with IPOPT
on the same discrete problem from the same start."""
from dataclasses import dataclass, field

from vi_planner.core import BoundaryState
from vi_planner.core.inequalities import Circle, Footprint, Inequalities, InequalityStructure, Polygon

PARK = ((0.0, 0.0, 0.0), (0.0, 0.5, 0.0), 3.0)
PASS = ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 3.0)


@dataclass(frozen=True)
class Case:
    """One request. ``start_from``: "free" (the planner's unconstrained plan) or a
    perturbation amplitude of the interpolated guess."""

    name: str
    system: str
    steps: int
    start: tuple
    goal: tuple
    horizon: float
    inequalities: Inequalities
    structure: InequalityStructure = field(default_factory=lambda: InequalityStructure(
        max_circles=2, max_polygons=1, max_footprint_circles=2))
    start_from: object = "free"
    constraint_form: str = "midpoint"
    #: False where the problem without inequalities has no minimum (the bicycle's shift
    #: steers into the singularity at |phi| = pi/2)
    has_free_minimum: bool = True

    def boundary(self):
        return BoundaryState(list(self.start)), BoundaryState(list(self.goal))


CASES = (
    Case("parking, force bound", "unicycle", 60, *PARK, Inequalities(bounds={"force": (-0.25, 0.25)})),
    Case("parking, speed bound", "unicycle", 60, *PARK, Inequalities(bounds={"speed": (-0.25, 0.25)})),
    Case("parking, one-sided yaw rate", "unicycle", 60, *PARK, Inequalities(bounds={"yaw_rate": (None, 1.0)})),
    Case("parking, force and speed", "unicycle", 60, *PARK,
         Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)})),
    Case("parking, torque bound", "unicycle", 60, *PARK, Inequalities(bounds={"torque": (-0.4, 0.4)})),
    Case("parking, strip in x", "unicycle", 60, *PARK, Inequalities(bounds={"x": (-0.03, 0.03)})),
    Case("circle in the way", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(1.0, 0.05, 0.3)], footprint=Footprint.disc(0.1)), start_from=0.3),
    Case("two circles", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(0.7, 0.05, 0.2), Circle(1.4, -0.05, 0.2)], footprint=Footprint.disc(0.05)),
         start_from=0.3),
    Case("polygon in the way", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Polygon([(0.8, -0.3), (1.2, -0.3), (1.2, 0.3), (0.8, 0.3)])],
                      footprint=Footprint.disc(0.05)), start_from=0.3),
    Case("circle and speed bound", "unicycle", 60, *PASS,
         Inequalities(bounds={"speed": (None, 0.9)}, obstacles=[Circle(1.0, 0.05, 0.3)],
                      footprint=Footprint.disc(0.1)), start_from=0.3),
    Case("two-circle footprint", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(1.0, 0.05, 0.25)], footprint=Footprint(((0.1, 0, 0.08), (-0.1, 0, 0.08)))),
         start_from=0.3),
    Case("bicycle steering bound", "bicycle", 50, (0.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), 8.0,
         Inequalities(bounds={"phi": (-0.6, 0.6)}), start_from=0.3, has_free_minimum=False),
    Case("particle, speed bound", "particle", 40, (0.0, 0.0, 0.0), (1.0, 0.5, 0.8), 2.0,
         Inequalities(bounds={"xdot": (None, 0.9)})),
)
