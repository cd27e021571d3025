"""Coordinates on the circle (headings): which representative of a goal angle is planned.

A system declares the coordinates that are angles (``MechanicalSystem.angle_coordinates``,
e.g. the unicycle's and the bicycle's heading theta); its description is 2 pi periodic in
them, so theta and theta + 2 pi k are the same configuration.  A goal angle is then only
defined modulo 2 pi (a quaternion gives yaw in (-pi, pi]), and the planner plans, by
default (``"nearest"``), the representative nearest the start:

    goal' = goal - 2 pi k,  k the integer with goal' - start in (-pi, pi].

A goal exactly half a turn away is reached turning in the positive sense (goal' = start +
pi); a goal already within (-pi, pi] of the start is used exactly as given.  ``"literal"``
plans the goal angle as given, for callers who mean whole turns (goal = start + 4 pi is
two turns).  The start is always used as given.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InvalidRequest

#: How goal angles are read: the representative nearest the start, or as given.
ANGLE_MODES = ("nearest", "literal")
TWO_PI = 2.0 * math.pi


def check_mode(angles) -> str:
    """``angles`` if it is one of ANGLE_MODES, else InvalidRequest naming the field."""
    if not isinstance(angles, str) or angles not in ANGLE_MODES:
        raise InvalidRequest(
            "angles",
            f"must be one of {ANGLE_MODES} ('nearest': a goal angle is taken modulo 2 pi, "
            f"the representative nearest the start; 'literal': as given), got {angles!r}",
        )
    return angles


def turns_to_nearest(start: float, goal: float) -> int:
    """The integer k with goal - 2 pi k - start in (-pi, pi] (0 whenever the rounded
    difference goal - start lies in (-pi, pi], so that such a goal is used as given)."""
    d = goal - start
    if -math.pi < d <= math.pi:
        return 0
    k = math.ceil((d - math.pi) / TWO_PI)
    # (the quotient's rounding can land one turn off next to a half turn)
    r = d - k * TWO_PI
    return k - 1 if r <= -math.pi else k + 1 if r > math.pi else k


def nearest_goal(angle_indices, p0: np.ndarray, pT: np.ndarray, angles: str = "nearest") -> np.ndarray:
    """The goal configuration to plan: ``pT`` with each angle coordinate replaced by its
    representative nearest ``p0`` (``angles="nearest"``), or ``pT`` itself (``"literal"``,
    or nothing to change: the very array, not a copy)."""
    if check_mode(angles) == "literal" or not angle_indices:
        return pT
    turns = [(i, turns_to_nearest(float(p0[i]), float(pT[i]))) for i in angle_indices]
    if not any(k for _, k in turns):
        return pT
    out = np.array(pT, float)
    for i, k in turns:
        if k:
            out[i] = pT[i] - k * TWO_PI
    return out


def goal_shifts(coordinate_names, angle_indices, given, planned) -> dict:
    """{name: {"given", "planned", "turns"}} for each angle coordinate whose planned value
    differs from the given one by whole turns (planned = given + 2 pi turns); {} if none."""
    given = np.asarray(given, float)
    out = {}
    for i in angle_indices:
        if planned[i] != given[i]:
            out[coordinate_names[i]] = {
                "given": float(given[i]),
                "planned": float(planned[i]),
                "turns": round(float(planned[i] - given[i]) / TWO_PI),
            }
    return out


def shift_note(shifts: dict) -> str:
    """The sentence a result's message gets when the goal was shifted (``goal_shifts``)."""
    parts = [f"{name} {s['given']:.6g} planned as {s['planned']:.6g}" for name, s in shifts.items()]
    return (f"goal {', '.join(parts)}: the same angle, the representative nearest the start "
            "(angles='literal' plans it as given)")


def turns_between(angle_indices, old: np.ndarray, new: np.ndarray) -> np.ndarray | None:
    """Whole turns k_i = round((new_i - old_i) / 2 pi) per coordinate (zero outside the
    angles), or None when there are none: shifting a plan that started at ``old`` by
    2 pi k gives an equally good plan that starts next to ``new``."""
    if not angle_indices:
        return None
    k = np.zeros(len(old))
    for i in angle_indices:
        k[i] = round((float(new[i]) - float(old[i])) / TWO_PI)
    return k if np.any(k) else None
