"""A map far from its frame's origin through the node: two real node processes load the
same map file, one with its origin as given (-10, -10) and one translated by 5e6 m, and
answer the same GetPlan request, translated: the published paths must agree to round-off
(a pose near 5e6 m has a resolution of 1e-9 m)."""
import numpy as np
import pytest

from harness import ROOT, NodeProcess, make_client
from vi_planner.ros import messages
from vi_planner.ros.client import make_pose

pytestmark = pytest.mark.ros

TB3 = ROOT / "test" / "data" / "maps"
SHIFT = 5e6


def map_file(tmp_path, dx, dy):
    path = tmp_path / f"tb3_{dx:g}_{dy:g}.yaml"
    path.write_text(f"image: {TB3 / 'tb3_sandbox.pgm'}\nresolution: 0.05\norigin: [{-10.0 + dx!r}, {-10.0 + dy!r}, 0.0]\n"
                    "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return path


def test_a_map_far_from_the_origin_publishes_the_path_of_the_same_map_at_the_origin(ros, tmp_path):
    procs = {}
    try:
        for name, shift in (("near", 0.0), ("far", SHIFT)):
            procs[name] = NodeProcess(tmp_path, f"/{name}", {
                "system": "unicycle", "map_yaml": str(map_file(tmp_path, shift, shift)), "map_topic": "''",
                "footprint": "[0.2]", "clearance": 0.03, "warm_start": False, "time_limit": 30.0,
                "log_dir": str(tmp_path / f"logs_{name}")})
        replies = {}
        for name, shift in (("near", 0.0), ("far", SHIFT)):
            client = make_client(ros, procs[name].name)
            assert client.wait_for_service(120.0), procs[name].output()
            replies[name] = client.plan(make_pose(-1.5 + shift, -0.5 + shift, 0.0, 0.0),
                                        make_pose(1.5 + shift, 0.5 + shift, 0.0, 0.0), timeout=120.0)
        near, far = replies["near"], replies["far"]
        assert near.ok and far.ok, (near.status.message, far.status.message)
        for key in ("cost", "iterations", "min_clearance", "horizon", "seed_length"):
            assert float(far.values[key]) == pytest.approx(float(near.values[key]), rel=1e-9), key
        t_near, xyz_near, yaw_near = messages.path_arrays(near.plan)
        t_far, xyz_far, yaw_far = messages.path_arrays(far.plan)
        np.testing.assert_allclose(t_far, t_near, atol=1e-9)
        assert np.max(np.abs(xyz_far[:, :2] - SHIFT - xyz_near[:, :2])) <= 1e-8
        assert np.max(np.abs(yaw_far - yaw_near)) <= 1e-8
        np.testing.assert_allclose(xyz_far[[0, -1], :2], [[-1.5 + SHIFT, -0.5 + SHIFT], [1.5 + SHIFT, 0.5 + SHIFT]],
                                   atol=1e-9)
    finally:
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]
