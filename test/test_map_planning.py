"""Random manoeuvres in the two real test maps, through real node processes that load the
map with ``map_yaml``, and ``vi-planner plan --map``.

Per map and system, 20 start/goal pairs in free space with a fixed seed, at least half of
them with the straight segment between start and goal through an obstacle.  At least
95 % must be solved; every failure must say why; no solved plan may be in collision,
checked independently of vi_planner: the test's own scipy EDT of the grid's obstacle
cells (rasterised at 1 cm) and the path resampled at 1 cm, for every footprint circle."""
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from harness import ROOT, NodeProcess, make_client
from vi_planner.maps import load_map
from vi_planner.ros import messages
from vi_planner.ros.client import make_pose

pytestmark = pytest.mark.ros

MAPS = {name: ROOT / "test" / "data" / "maps" / f"{name}.yaml" for name in ("tb3_sandbox", "depot")}
CLEARANCE = 0.03
FOOTPRINTS = {  # body-frame circles (x, y, r); the bicycle's pose is its rear axle
    "unicycle": [(0.0, 0.0, 0.2)],
    "bicycle": [(0.0, 0.0, 0.12), (0.15, 0.0, 0.12), (0.3, 0.0, 0.12)],
}
PAIRS = 20
SUB = 5  # 1 cm sub-cells of the 5 cm maps


class Raster:
    """The test's own distance to the obstacle cells (occupancy >= 65 or unknown, and the
    outside), by scipy's EDT on a 1 cm raster: exact to within one sub-cell."""

    def __init__(self, grid):
        self.grid = grid
        obstacle = (grid.data >= 65) | (grid.data < 0)
        fine = np.pad(np.kron(obstacle, np.ones((SUB, SUB), bool)), SUB, constant_values=True)
        self.step = grid.resolution / SUB
        self.dist = ndimage.distance_transform_edt(~fine) * self.step
        self.coarse = ndimage.distance_transform_edt(~obstacle) * grid.resolution

    def clearance(self, xy):
        xy = np.atleast_2d(xy)
        i = np.floor((xy[:, 1] - self.grid.origin[1]) / self.step).astype(int) + SUB
        j = np.floor((xy[:, 0] - self.grid.origin[0]) / self.step).astype(int) + SUB
        ok = (i >= 0) & (j >= 0) & (i < self.dist.shape[0]) & (j < self.dist.shape[1])
        out = np.zeros(len(xy))
        out[ok] = self.dist[i[ok], j[ok]] - self.step  # the sub-cell's worst point
        return out


def centres(x, y, yaw, footprint):
    return [np.column_stack([x + np.cos(yaw) * bx - np.sin(yaw) * by, y + np.sin(yaw) * bx + np.cos(yaw) * by])
            for bx, by, _ in footprint]


def resample(t, xyz, yaw, step=0.01):
    """Poses along the path, linear between samples, at most ``step`` apart (and heading
    steps small enough that offset circles move at most ``step``)."""
    out = []
    for k in range(len(t) - 1):
        d = max(np.hypot(*(xyz[k + 1, :2] - xyz[k, :2])), 0.3 * abs(yaw[k + 1] - yaw[k]))
        n = max(1, int(math.ceil(d / step)))
        s = np.arange(n) / n
        out.append(np.column_stack([xyz[k, 0] + s * (xyz[k + 1, 0] - xyz[k, 0]),
                                    xyz[k, 1] + s * (xyz[k + 1, 1] - xyz[k, 1]),
                                    yaw[k] + s * (yaw[k + 1] - yaw[k])]))
    out.append([[xyz[-1, 0], xyz[-1, 1], yaw[-1]]])
    return np.vstack(out)


def draw_pairs(raster, footprint, rng):
    """PAIRS start/goal poses in one connected free region, at least half with the straight
    segment blocked; the footprint keeps clearance + 5 cm at both."""
    g = raster.grid
    c = np.mean(np.array(footprint)[:, :2], axis=0)
    reach = max(math.hypot(bx - c[0], by - c[1]) + r for bx, by, r in footprint) + CLEARANCE
    free = raster.coarse >= reach + g.resolution * 1.5
    labels, n = ndimage.label(free, structure=np.ones((3, 3)))
    biggest = 1 + int(np.argmax(ndimage.sum(free, labels, range(1, n + 1))))
    cells = np.argwhere(labels == biggest)

    def pose():
        i, j = cells[rng.integers(len(cells))]
        yaw = rng.uniform(-math.pi, math.pi)
        cx, cy = g.origin[0] + (j + 0.5) * g.resolution, g.origin[1] + (i + 0.5) * g.resolution
        return cx - math.cos(yaw) * c[0] + math.sin(yaw) * c[1], cy - math.sin(yaw) * c[0] - math.cos(yaw) * c[1], yaw

    def clear(p):
        return all(raster.clearance(ctr)[0] >= r + CLEARANCE + 0.05
                   for (_, _, r), ctr in zip(footprint, centres(p[0], p[1], p[2], footprint)))

    def blocked(a, b):
        s = np.linspace(0, 1, int(np.hypot(b[0] - a[0], b[1] - a[1]) / 0.01) + 2)
        xy = np.column_stack([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])])
        return raster.clearance(xy).min() < max(r for *_, r in footprint)

    pairs, n_blocked = [], 0
    while len(pairs) < PAIRS:
        a, b = pose(), pose()
        if not (clear(a) and clear(b)) or np.hypot(b[0] - a[0], b[1] - a[1]) < 0.5:
            continue
        is_blocked = blocked(a, b)
        if not is_blocked and len(pairs) - n_blocked >= PAIRS // 2:
            continue  # keep at least half blocked
        pairs.append((a, b, is_blocked))
        n_blocked += is_blocked
    return pairs


@pytest.mark.parametrize("system", ["unicycle", "bicycle"])
@pytest.mark.parametrize("map_name", list(MAPS))
def test_random_manoeuvres_in_real_maps(ros, tmp_path, map_name, system):
    footprint = FOOTPRINTS[system]
    raster = Raster(load_map(MAPS[map_name]))
    rng = np.random.default_rng(11 + len(map_name) + len(system))
    pairs = draw_pairs(raster, footprint, rng)
    assert sum(b for *_, b in pairs) >= PAIRS / 2
    params = {"system": system, "map_yaml": str(MAPS[map_name]), "map_topic": "''",
              "footprint": "[" + ", ".join(str(v) for c in footprint for v in c) + "]",
              "clearance": CLEARANCE, "max_iterations": 1000, "time_limit": 60.0, "warm_start": False,
              "log_dir": str(tmp_path / "logs")}
    if system == "bicycle":
        params.update({"bicycle.wheelbase": 0.3, "bounds.phi": "[-0.6, 0.6]"})
    proc = NodeProcess(tmp_path, f"/{system}_{map_name}", params)
    solved, failures, report = 0, [], []
    try:
        client = make_client(ros, proc.name)
        assert client.wait_for_service(120.0), proc.output()
        for k, (a, b, is_blocked) in enumerate(pairs):
            z = 0.0
            try:
                reply = client.plan(make_pose(a[0], a[1], z, a[2]), make_pose(b[0], b[1], z, b[2]), timeout=180.0)
            except TimeoutError as exc:
                raise AssertionError(f"{exc}\n{proc.output()[-3000:]}") from None
            v = reply.values
            report.append(f"{k}: blocked={is_blocked} {v['status']} T={v['horizon']} "
                          f"clear={v['min_clearance']} it={v['iterations']}")
            if not reply.ok:
                assert reply.status.message and v["status"], "a failure must say why"
                failures.append(f"{k}: {reply.status.message}")
                continue
            solved += 1
            t, xyz, yaw = messages.path_arrays(reply.plan)
            yaw = np.unwrap(yaw)
            # The path through its samples, and the first and last poses as requested.
            np.testing.assert_allclose(xyz[[0, -1], :2], [a[:2], b[:2]], atol=1e-6)
            dense = resample(t, xyz, yaw)
            for (_, _, r), ctr in zip(footprint, centres(dense[:, 0], dense[:, 1], dense[:, 2], footprint)):
                gap = raster.clearance(ctr).min() - r
                assert gap >= -0.011, f"pair {k}: solved plan in collision by {-gap:.3f} m (test's EDT)"
            assert float(v["min_clearance"]) >= 0
    finally:
        assert proc.stop() == 0, proc.output()[-3000:]
    print(f"\n{map_name} {system}: solved {solved}/{len(pairs)}\n" + "\n".join(report + failures))
    assert solved >= 0.95 * len(pairs), f"solved {solved}/{len(pairs)}:\n" + "\n".join(failures)


def test_cli_plans_in_a_map_file():
    cmd = [sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
           "--map", str(MAPS["tb3_sandbox"]), "--footprint", "0.2"]
    ok = subprocess.run(cmd + ["--start=-1.5,-0.5,0", "--goal", "1.5,0.5,0"], capture_output=True, text=True,
                        timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "solved" in ok.stdout and "(path)" in ok.stdout
    bad = subprocess.run(cmd + ["--start=0,-1,0", "--goal", "1.5,0.5,0"], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "start: (0.000, -1.000) is in collision" in bad.stderr


def test_a_map_re_plan_after_a_larger_goal_move_does_not_crawl_from_the_warm_multipliers():
    """tb3_sandbox, the unicycle: after the goal moved by 10 % of the start-goal distance,
    the re-plan from the last plan's slacks and multipliers (monotone barrier, at the last
    plan's barrier parameter) took 186 interior-point iterations, against 18 for a fresh
    start from the same nodes.  The warm start now gets WARM_FIELD_ITERATIONS, then the
    same nodes start again fresh: the same plan, in at most WARM_FIELD_ITERATIONS + 25."""
    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
    from vi_planner.core.constrained_solve import WARM_FIELD_ITERATIONS
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    prepared = PreparedMap(load_map(MAPS["tb3_sandbox"]))
    start, goal, moved = (BoundaryState(q) for q in ([-0.425, 1.975, 2.4958], [1.625, 0.475, 1.7322],
                                                       [1.879, 0.602, 1.7322]))

    def planner():
        return MapPlanner(Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=1000, time_limit=60.0)),
                          prepared)

    mp = planner()
    first = mp.plan(start, goal, None, settings)
    assert first.success, first.message
    again = mp.plan(start, moved, None, settings, previous=first.result)
    cold = planner().plan(start, moved, None, settings)
    assert again.success and cold.success, (again.message, cold.message)
    assert again.result.stats["start"] == "given plan"
    assert again.result.stats["warm_iterations"] == WARM_FIELD_ITERATIONS
    assert again.result.stats["interior_point_iterations"] <= WARM_FIELD_ITERATIONS + 25
    assert again.result.cost == pytest.approx(cold.result.cost, rel=1e-6)


def test_a_start_heading_across_pi_plans_as_on_its_other_branch():
    """tb3_sandbox, the unicycle heading west: a yaw read as 3.15 - 2 pi (as a quaternion
    gives it, in (-pi, pi]) against a grid path heading of about 3.1.  The guess took
    the path's headings as they came and the plan turned a whole turn (cost 0.41 against
    0.12 with the yaw given as 3.15), cold and warm; a warm re-plan from the last plan
    (headings about 3.1) did the same.  Both now plan as on the start's branch: the cost
    of the yaw given as 3.15, with headings that stay within a turn."""
    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    prepared = PreparedMap(load_map(MAPS["tb3_sandbox"]))

    def planner():
        return MapPlanner(Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=1000, time_limit=60.0)),
                          prepared)

    goal = BoundaryState([-0.425, 0.975, 3.1])
    mp = planner()
    first = mp.plan(BoundaryState([1.625, 0.475, 3.1]), goal, None, settings)
    assert first.success, first.message
    across = BoundaryState([1.6, 0.475, 3.15 - 2 * math.pi])
    ref = planner().plan(BoundaryState([1.6, 0.475, 3.15]), goal, None, settings)
    cold = planner().plan(across, goal, None, settings)
    warm = mp.plan(across, goal, None, settings, previous=first.result)
    for plan in (ref, cold, warm):
        assert plan.success, plan.message
        assert np.ptp(plan.result.q[:, 2]) < math.pi, plan.result.q[:, 2]
    assert cold.result.cost == pytest.approx(ref.result.cost, rel=1e-6)
    assert warm.result.stats["start"] == "given plan" and warm.result.stats["warm_start_turns"] == {"theta": -1}
    assert warm.result.cost == pytest.approx(cold.result.cost, rel=1e-6)


def test_a_plan_whose_nodes_straddle_the_obstacles_says_to_raise_steps():
    """tb3_sandbox, the unicycle (a 0.2 m disc) over a 3.5 m seed path with 10 steps:
    0.35 m of path per step, and the solve fails (IPOPT: infeasible), with advice on the
    horizon, the bounds and the clearance only.  The message now also says how many
    steps keep a step within the footprint's radius, and with that many the same request
    is solved."""
    import re
    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    prepared = PreparedMap(load_map(MAPS["tb3_sandbox"]))
    start, goal = BoundaryState([-0.425, 1.975, 2.4958]), BoundaryState([1.625, -0.475, 1.7322])

    def plan(steps):
        return MapPlanner(Planner(get_system("unicycle"), steps, PlannerOptions(time_limit=30.0)),
                          prepared).plan(start, goal, None, settings)

    coarse = plan(10)
    assert not coarse.success
    m = re.search(r"the seed path is (\S+) m long, (\S+) m per step, more than the footprint's radius of 0.2 m, "
                  r"so the nodes may straddle the obstacles: raise steps \(about (\d+) keep a step within the radius\)",
                  coarse.message)
    assert m, coarse.message
    length, need = float(m.group(1)), int(m.group(3))
    assert length == pytest.approx(coarse.seed.length, rel=1e-2) and need == math.ceil(coarse.seed.length / 0.2)
    fine = plan(need)
    assert fine.success, fine.message
    assert "raise steps" not in fine.message
