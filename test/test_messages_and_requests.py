"""Message <-> core conversion: the node's request rules and the result messages.

These tests need no ROS graph (no rclpy.init): messages are plain rclpy message objects
and the planner, where one is needed, is a stand-in with the core's result attributes.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Odometry
from numpy.testing import assert_allclose

from vi_planner.ros import messages, rclpy_compat
from vi_planner.ros import requests
from vi_planner.core import InvalidRequest, get_system

SEC = 1_000_000_000


def pose(x=0.0, y=0.0, z=0.0, yaw=0.0, frame="map", stamp_ns=0):
    p = PoseStamped()
    p.header.frame_id = frame
    p.header.stamp = messages.ns_to_stamp(stamp_ns)
    p.pose.position.x, p.pose.position.y, p.pose.position.z = float(x), float(y), float(z)
    p.pose.orientation = messages.quaternion_from_yaw(yaw)
    return p


def odometry(x=0.0, y=0.0, yaw=0.0, vx=0.0, vy=0.0, vz=0.0, wz=0.0, frame="map", stamp_ns=0):
    o = Odometry()
    o.header.frame_id = frame
    o.header.stamp = messages.ns_to_stamp(stamp_ns)
    o.child_frame_id = "base_link"
    o.pose.pose = pose(x, y, 0.0, yaw).pose
    o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.linear.z = vx, vy, vz
    o.twist.twist.angular.z = wz
    return o


def request(system, start, goal, **kw):
    kw.setdefault("frame_id", "map")
    kw.setdefault("horizon", 2.0)
    kw.setdefault("now_ns", 100 * SEC)
    return requests.plan_request(system, start, goal, **kw)


@pytest.fixture(scope="module")
def systems():
    return {name: get_system(name) for name in ("particle", "unicycle", "bicycle")}


# ------------------------------------------------------------------ geometry


@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, 3.0, -3.1])
def test_yaw_quaternion_round_trip(yaw):
    assert messages.yaw_from_quaternion(messages.quaternion_from_yaw(yaw), "f") == pytest.approx(yaw, abs=1e-12)


def test_non_unit_quaternion_is_refused():
    """A forgotten normalisation is bad input, not silently rescaled."""
    q = messages.quaternion_from_yaw(0.8)
    with pytest.raises(InvalidRequest) as err:
        messages.yaw_from_quaternion(Quaternion(x=0.0, y=0.0, z=3 * q.z, w=3 * q.w), "goal.pose.orientation")
    assert err.value.field == "goal.pose.orientation"
    assert str(err.value) == (
        f"goal.pose.orientation: orientation (0.0, 0.0, {3 * q.z}, {3 * q.w}) is not a unit quaternion "
        "(norm 3); normalise it, or for heading θ send (x, y, z, w) = (0, 0, sin(θ/2), cos(θ/2))")


def test_nearly_unit_quaternion_typed_by_hand_is_accepted():
    # 0.389, 0.921: heading 0.8 rad to three digits (the README's example)
    assert messages.yaw_from_quaternion(Quaternion(x=0.0, y=0.0, z=0.389, w=0.921), "f") == pytest.approx(0.8, abs=2e-3)


def test_zero_quaternion_is_refused_with_a_hint():
    with pytest.raises(InvalidRequest) as err:
        messages.yaw_from_quaternion(Quaternion(x=0.0, y=0.0, z=0.0, w=0.0), "goal.pose.orientation")
    assert err.value.field == "goal.pose.orientation"
    assert "sin(θ/2)" in str(err.value)


def test_pose_fills_each_systems_coordinates(systems):
    p = pose(1.0, 2.0, 3.0, yaw=0.5).pose
    assert_allclose(messages.configuration_from_pose(systems["particle"], p, "g"), [1, 2, 3])
    assert_allclose(messages.configuration_from_pose(systems["unicycle"], p, "g"), [1, 2, 0.5])
    # The bicycle's steering angle is not part of a pose: 0 at the boundary.
    assert_allclose(messages.configuration_from_pose(systems["bicycle"], p, "g"), [1, 2, 0.5, 0])


def test_particle_ignores_orientation_even_if_invalid(systems):
    p = pose(1.0, 2.0, 3.0).pose
    p.orientation = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    assert_allclose(messages.configuration_from_pose(systems["particle"], p, "g"), [1, 2, 3])


def test_non_finite_position_is_refused(systems):
    p = pose(float("nan"), 0.0).pose
    with pytest.raises(InvalidRequest) as err:
        messages.configuration_from_pose(systems["unicycle"], p, "goal.pose")
    assert err.value.field == "goal.pose.position.x"


@pytest.mark.parametrize("system, where, field, says", [
    ("unicycle", "position.z", "goal.pose.position.z", "must be finite"),  # a coordinate the unicycle does not use
    ("particle", "orientation.x", "goal.pose.orientation", "must be finite"),  # an orientation the particle ignores
    ("bicycle", "orientation.w", "goal.pose.orientation", "is not a rotation"),
])
def test_non_finite_numbers_a_system_does_not_use_are_refused(systems, system, where, field, says):
    for bad in (float("nan"), float("inf")):
        p = pose(1.0, 2.0, 0.0, yaw=0.5).pose
        part, axis = where.split(".")
        setattr(getattr(p, part), axis, bad)
        with pytest.raises(InvalidRequest) as err:
            messages.configuration_from_pose(systems[system], p, "goal.pose")
        assert err.value.field == field
        assert says in str(err.value)


def test_non_finite_odometry_twist_components_are_refused(systems):
    odom = odometry(1.0, 2.0, 0.3, vx=0.5, wz=0.2)
    odom.twist.twist.angular.x = float("nan")  # not used by any planar system
    with pytest.raises(InvalidRequest) as err:
        messages.state_from_odometry(systems["unicycle"], odom)
    assert err.value.field == "start.twist" and "angular.x" in str(err.value)


def test_odometry_twist_is_rotated_from_the_body_frame(systems):
    yaw = 0.7
    q, v = messages.state_from_odometry(systems["unicycle"], odometry(1.0, 2.0, yaw, vx=0.5, wz=0.2))
    assert_allclose(q, [1, 2, yaw])
    assert_allclose(v, [0.5 * math.cos(yaw), 0.5 * math.sin(yaw), 0.2], atol=1e-12)
    assert systems["unicycle"].constraint_violation(q, v) < 1e-12


def test_odometry_of_the_particle_is_its_world_velocity(systems):
    q, v = messages.state_from_odometry(systems["particle"], odometry(1.0, 0.5, vx=1.0, vy=2.0, vz=0.5))
    assert_allclose(v, [1.0, 2.0, 0.5])


def test_the_particles_odometry_twist_is_rotated_by_a_quaternion_with_a_1e300_component(systems):
    # (0, 0, 1e300, 1e300) is the heading pi/2 scaled: its norm overflows a sum of squares,
    # which made it the identity; the twist is rotated by it as by the unit quaternion.
    import warnings

    scaled = odometry(1.0, 0.5, vx=1.0, vy=2.0, vz=0.5)
    o = scaled.pose.pose.orientation
    o.x, o.y, o.z, o.w = 0.0, 0.0, 1e300, 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, v = messages.state_from_odometry(systems["particle"], scaled)
    _, unit = messages.state_from_odometry(systems["particle"], odometry(1.0, 0.5, math.pi / 2, vx=1.0, vy=2.0, vz=0.5))
    assert_allclose(v, unit, atol=1e-12)
    assert_allclose(v, [-2.0, 1.0, 0.5], atol=1e-12)


@pytest.mark.parametrize("component", "xyzw")
def test_a_pose_orientation_component_of_1e300_is_refused_without_a_warning(systems, component):
    import warnings

    p = pose(1.0, 2.0)
    setattr(p.pose.orientation, component, 1e300)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InvalidRequest) as err:
            request(systems["unicycle"], p, pose(2.0, 2.0))
    assert err.value.field == "start.pose.orientation" and "is not a rotation" in str(err.value)


# ------------------------------------------------------------------ request rules


def test_rest_to_rest_from_poses(systems):
    r = request(systems["unicycle"], pose(0, 0, yaw=0.1), pose(1, 0.5, yaw=0.8))
    assert_allclose(r.start.q, [0, 0, 0.1])
    assert_allclose(r.start.v, [0, 0, 0])
    assert_allclose(r.goal.q, [1, 0.5, 0.8])
    assert r.goal.v is None  # core default: at rest
    assert (r.start_source, r.horizon, r.horizon_source) == ("pose", 2.0, "parameter")
    assert r.start_ns == 100 * SEC  # unstamped: the plan starts now


@pytest.mark.parametrize("which", ["start", "goal"])
def test_wrong_frame_is_refused_naming_the_expected_frame(systems, which):
    poses = {"start": pose(), "goal": pose(1.0)}
    poses[which].header.frame_id = "odom"
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], poses["start"], poses["goal"])
    assert err.value.field == f"{which}.header.frame_id"
    assert "'odom'" in str(err.value) and "expected 'map'" in str(err.value)
    assert "TF" in str(err.value)


def test_a_huge_frame_name_is_cut_in_the_message(systems):
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], pose(frame="x" * 100_000), pose(1.0))
    assert str(err.value) == (
        f"start.header.frame_id: is {'x' * 64!r}... (100000 characters), expected 'map' (the frame_id "
        "parameter); vi_planner does no TF lookup, so transform the pose into that frame first")


def test_leading_slash_names_the_same_frame(systems):
    r = request(systems["particle"], pose(frame="/map"), pose(1.0, frame="map"))
    assert r.start_source == "pose"


def test_empty_goal_frame_is_refused(systems):
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], pose(), pose(1.0, frame=""))
    assert err.value.field == "goal.header.frame_id"


def test_stamps_give_the_horizon(systems):
    r = request(systems["particle"], pose(stamp_ns=50 * SEC), pose(1.0, stamp_ns=53 * SEC + SEC // 2))
    assert (r.horizon, r.horizon_source, r.start_ns) == (3.5, "stamps", 50 * SEC)


@pytest.mark.parametrize("t_start, t_goal, message", [
    (50, 50, "goal.header.stamp: equals start.header.stamp, so the horizon from the stamps would be 0 s; "
             "stamp the goal later than the start (horizon = goal - start), or leave either stamp zero "
             "to use the horizon parameter (1.25 s)"),
    (50, 40, "goal.header.stamp: is 10 s before start.header.stamp, so the horizon from the stamps would "
             "be -10 s; stamp the goal later than the start (horizon = goal - start), or leave either "
             "stamp zero to use the horizon parameter (1.25 s)"),
    (50, 50 + 3601, "goal.header.stamp: the horizon from the stamps, 3601 s, is outside [0.001, 3600] s "
                    "(the range of the horizon parameter)"),
])
def test_stamps_that_give_no_valid_horizon_are_refused(systems, t_start, t_goal, message):
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], pose(stamp_ns=t_start * SEC), pose(1.0, stamp_ns=t_goal * SEC), horizon=1.25)
    assert err.value.field == "goal.header.stamp" and str(err.value) == message


@pytest.mark.parametrize("t_start, t_goal", [(0, 40), (50, 0)])
def test_otherwise_the_horizon_parameter(systems, t_start, t_goal):
    r = request(systems["particle"], pose(stamp_ns=t_start * SEC), pose(1.0, stamp_ns=t_goal * SEC), horizon=1.25)
    assert (r.horizon, r.horizon_source) == (1.25, "parameter")
    assert r.start_ns == (t_start * SEC if t_start else 100 * SEC)


def test_empty_start_frame_uses_odometry(systems):
    odom = odometry(0.2, 0.1, 0.3, vx=0.4, wz=0.1, stamp_ns=100 * SEC - SEC // 10)
    r = request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=0.5)
    assert r.start_source == "odometry"
    assert_allclose(r.start.q, [0.2, 0.1, 0.3])
    assert_allclose(r.start.v, [0.4 * math.cos(0.3), 0.4 * math.sin(0.3), 0.1])


def test_odometry_start_without_odometry_is_refused(systems):
    with pytest.raises(InvalidRequest) as err:
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=None, odom_topic="/robot/odom")
    assert err.value.field == "start"
    assert "/robot/odom" in str(err.value) and "no nav_msgs/Odometry" in str(err.value)


def test_stale_odometry_is_refused_with_its_age(systems):
    odom = odometry(stamp_ns=98 * SEC)
    with pytest.raises(InvalidRequest) as err:
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=0.5)
    assert "2 s old" in str(err.value) and "odom_max_age=0.5" in str(err.value)


def test_unstamped_odometry_ages_from_its_arrival(systems):
    odom = odometry(stamp_ns=0)
    r = request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom,
                odometry_received_ns=100 * SEC - 1000, odom_max_age=0.5)
    assert r.start_source == "odometry"


def test_odometry_in_another_frame_is_refused(systems):
    odom = odometry(frame="odom", stamp_ns=100 * SEC)
    with pytest.raises(InvalidRequest) as err:
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=0.5)
    assert err.value.field == "odometry.header.frame_id"


def stamped(sec, nanosec, **kw):
    p = pose(**kw)
    p.header.stamp = Time(sec=sec, nanosec=nanosec)
    return p


@pytest.mark.parametrize("which, sec, nanosec, field, message", [
    # start -5 s, goal +5 s: refused, not a fall back on the horizon parameter.
    ("start", -5, 0, "start.header.stamp.sec",
     "is -5; a stamp is a time since the epoch and cannot be negative (0 means unset)"),
    ("goal", -1, 999_999_999, "goal.header.stamp.sec",
     "is -1; a stamp is a time since the epoch and cannot be negative (0 means unset)"),
    # nanosec 1.5e9 with sec 0: refused, not read as T = 1.5 s from the stamps.
    ("goal", 0, 1_500_000_000, "goal.header.stamp.nanosec",
     "is 1500000000, must be below 1000000000; carry whole seconds into goal.header.stamp.sec"),
    ("start", 50, 1_000_000_000, "start.header.stamp.nanosec",
     "is 1000000000, must be below 1000000000; carry whole seconds into start.header.stamp.sec"),
])
def test_stamps_out_of_range_are_refused_naming_the_field(systems, which, sec, nanosec, field, message):
    good = {"start": pose(stamp_ns=5 * SEC), "goal": pose(1.0, stamp_ns=55 * SEC)}
    good[which] = stamped(sec, nanosec, x=1.0 if which == "goal" else 0.0)
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], good["start"], good["goal"])
    assert err.value.field == field and str(err.value) == f"{field}: {message}"


def test_the_largest_valid_nanosec_is_accepted(systems):
    r = request(systems["particle"], stamped(50, 999_999_999), pose(1.0, stamp_ns=52 * SEC))
    assert r.horizon == pytest.approx(1.000000001, abs=1e-15) and r.horizon_source == "stamps"


def test_odometry_stamp_out_of_range_is_refused(systems):
    odom = odometry(stamp_ns=0)
    odom.header.stamp = Time(sec=99, nanosec=2_000_000_000)
    with pytest.raises(InvalidRequest) as err:
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=5.0)
    assert err.value.field == "odometry.header.stamp.nanosec"


@pytest.mark.parametrize("ahead", [3600.0, 5.0, 0.11])
def test_odometry_from_the_future_is_refused_with_the_reason(systems, ahead):
    """An hour ahead is refused: a negative age would never be too old."""
    odom = odometry(stamp_ns=100 * SEC + round(ahead * SEC))
    with pytest.raises(InvalidRequest) as err:
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=1.0,
                odom_topic="/robot/odom", odom_future_tolerance=0.1)
    assert err.value.field == "odometry.header.stamp"
    assert str(err.value) == (
        f"odometry.header.stamp: latest odometry on /robot/odom is stamped {ahead:.3g} s ahead of the "
        "node's clock, more than odom_future_tolerance=0.1 s; check that the odometry publisher's clock "
        "and the node's agree (NTP/chrony) and that use_sim_time is the same for both")


@pytest.mark.parametrize("ahead, tolerance", [(0.09, 0.1), (0.1, 0.1), (2.0, 2.5)])
def test_odometry_slightly_ahead_within_the_tolerance_is_used(systems, ahead, tolerance):
    odom = odometry(0.2, stamp_ns=100 * SEC + round(ahead * SEC))
    r = request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odom, odom_max_age=1.0,
                odom_future_tolerance=tolerance)
    assert r.start_source == "odometry" and r.start.q[0] == 0.2


def test_the_default_future_tolerance_is_the_parameters_default(systems):
    from vi_planner.ros.params import DEFAULTS

    assert DEFAULTS["odom_future_tolerance"] == requests.ODOM_FUTURE_TOLERANCE == 0.1
    with pytest.raises(InvalidRequest):  # default of plan_request: the same 0.1 s
        request(systems["unicycle"], pose(frame=""), pose(1.0), odometry=odometry(stamp_ns=100 * SEC + SEC // 5))


def test_a_clock_at_zero_refuses_every_request(systems):
    """use_sim_time true and no /clock yet: the node's clock reads 0."""
    with pytest.raises(InvalidRequest) as err:
        request(systems["particle"], pose(), pose(1.0), now_ns=0)
    assert err.value.field == "clock"
    assert "use_sim_time is true and no /clock message has arrived" in str(err.value)


# ------------------------------------------------------------------ results


def fake_result(system, T=2.0, N=5, success=True):
    """An object with the core PlanResult attributes the conversions read."""
    path_t = np.linspace(0.0, T, N)
    path_q = np.outer(path_t / T, np.arange(1, system.n + 1, dtype=float))
    u_t = (np.arange(1, N - 1) - 0.5) * T / (N - 1)
    u = np.column_stack([np.sin(u_t + i) for i in range(len(system.control_names))])
    return SimpleNamespace(
        success=success, status="solved" if success else "max iterations",
        message="solved in 3 iterations" if success else "no convergence within 1 iterations",
        cost=1.5, iterations=3, solve_time=0.01, constraint_residual=1e-12,
        stationarity_residual=2e-10, path_t=path_t, path_q=path_q, u_t=u_t, u=u,
    )


def test_path_is_stamped_from_plan_start_with_heading(systems):
    s = systems["unicycle"]
    res = fake_result(s)
    start_ns = 1_700_000_000 * SEC + 123
    path = messages.path_message(s, res, "map", start_ns)
    assert path.header.frame_id == "map" and messages.stamp_to_ns(path.header.stamp) == start_ns
    assert len(path.poses) == 5
    assert all(p.header.frame_id == "map" for p in path.poses)
    t, xyz, yaw = messages.path_arrays(path)
    assert_allclose(t, res.path_t, atol=1e-9)
    assert_allclose(xyz[:, :2], res.path_q[:, :2])
    assert_allclose(xyz[:, 2], 0.0)
    assert_allclose(yaw, res.path_q[:, 2], atol=1e-12)
    assert messages.stamp_to_ns(path.poses[-1].header.stamp) == start_ns + 2 * SEC


def test_particle_path_keeps_z_and_identity_orientation(systems):
    s = systems["particle"]
    path = messages.path_message(s, fake_result(s), "map", 0)
    _, xyz, _ = messages.path_arrays(path)
    assert_allclose(xyz[-1], [1, 2, 3])
    assert path.poses[-1].pose.orientation.w == 1.0


def test_controls_are_effort_at_time_from_start(systems):
    s = systems["bicycle"]
    res = fake_result(s)
    traj = messages.controls_message(s, res, "map", 7 * SEC)
    assert list(traj.joint_names) == ["drive_force", "steering_torque"]
    names, t, u = messages.controls_arrays(traj)
    assert_allclose(t, res.u_t, atol=1e-9)
    assert_allclose(u, res.u)
    assert messages.stamp_to_ns(traj.header.stamp) == 7 * SEC
    assert messages.controls_message(s, None, "map", 0).points == []


# The builders fill message slots directly (for speed); the result must be exactly what
# the constructors give.  These are the old, constructor-based conversions.
def reference_path(system, result, frame_id, start_ns):
    from nav_msgs.msg import Path

    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = messages.ns_to_stamp(start_ns)
    coords = system.pose_coordinates
    for t, q in zip(np.asarray(result.path_t, float), np.asarray(result.path_q, float)):
        p = PoseStamped()
        p.header.frame_id = frame_id
        p.header.stamp = messages.ns_to_stamp(start_ns + int(round(t * 1e9)))
        for axis in "xyz":
            if axis in coords:
                setattr(p.pose.position, axis, float(q[coords[axis]]))
        if "yaw" in coords:
            p.pose.orientation = messages.quaternion_from_yaw(float(q[coords["yaw"]]))
        path.poses.append(p)
    return path


def reference_controls(system, result, frame_id, start_ns):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    traj = JointTrajectory()
    traj.header.frame_id = frame_id
    traj.header.stamp = messages.ns_to_stamp(start_ns)
    traj.joint_names = list(system.control_names)
    for t, u in zip(np.asarray(result.u_t, float), np.asarray(result.u, float)):
        point = JointTrajectoryPoint()
        point.effort = [float(x) for x in np.atleast_1d(u)]
        point.time_from_start = messages.seconds_to_duration(t)
        traj.points.append(point)
    return traj


@pytest.mark.parametrize("name", ["particle", "unicycle", "bicycle"])
def test_fast_builders_give_the_constructors_messages(systems, name):
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    s = systems[name]
    res = fake_result(s)
    res.path_t = np.linspace(0.0, 2.0, 7) + np.array([0, 0.5e-9, 1.5e-9, 2.5e-9, 1e-3, 0.3333333, 0])
    res.path_q = np.random.default_rng(3).normal(size=(7, s.n)) * 10
    for start_ns in (0, 1_700_000_000 * SEC + 999_999_999):
        path = messages.path_message(s, res, "map", start_ns)
        assert path == reference_path(s, res, "map", start_ns)
        assert deserialize_message(serialize_message(path), Path) == path  # rclpy's C side reads it
        controls = messages.controls_message(s, res, "odom", start_ns)
        assert controls == reference_controls(s, res, "odom", start_ns)
        assert deserialize_message(serialize_message(controls), JointTrajectory) == controls
    assert rclpy_compat._slots_match(PoseStamped)  # else the fast path is silently not used


def test_status_levels_and_values():
    ok = messages.status_message(True, "fine", {"system": "unicycle", "cost": 0.1 + 0.2, "iterations": 3})
    assert ok.level == DiagnosticStatus.OK and messages.status_level(ok) == 0
    assert messages.status_values(ok) == {"system": "unicycle", "cost": repr(0.1 + 0.2), "iterations": "3"}
    assert float(messages.status_values(ok)["cost"]) == 0.1 + 0.2  # full precision
    bad = messages.status_message(False, "why", {})
    assert bad.level == DiagnosticStatus.ERROR and messages.status_level(bad) == 2
    assert messages.status_level(SimpleNamespace(level=2)) == 2  # as MCAP readers decode it


def test_time_helpers():
    assert messages.stamp_to_ns(Time(sec=3, nanosec=5)) == 3 * SEC + 5
    assert messages.stamp_to_ns(messages.ns_to_stamp(12 * SEC + 7)) == 12 * SEC + 7
    d = messages.seconds_to_duration(1.25)
    assert (d.sec, d.nanosec) == (1, 250_000_000)


# ------------------------------------------------------------------ respond


class FakePlanner:
    steps = 5

    def __init__(self, system, result=None, error=None):
        self.system, self.result, self.error, self.calls = system, result, error, []

    def solve(self, start, goal, horizon, warm_start=True, inequalities=None):
        self.calls.append((start, goal, horizon))
        if self.error:
            raise self.error
        return self.result


def test_respond_success(systems):
    s = systems["unicycle"]
    planner = FakePlanner(s, fake_result(s))
    out = requests.respond(planner, s, pose(), pose(1.0), frame_id="map", horizon=2.0, now_ns=5 * SEC)
    assert out.ok and len(out.path.poses) == 5 and len(out.controls.points) == 3
    assert out.values["status"] == "solved" and out.values["plan_start_ns"] == 5 * SEC
    assert tuple(out.values)[: len(requests.STATUS_KEYS)] == requests.STATUS_KEYS
    assert messages.status_level(out.status_msg()) == 0


def test_respond_solver_failure_gives_empty_plan_and_reason(systems):
    s = systems["unicycle"]
    planner = FakePlanner(s, fake_result(s, success=False))
    out = requests.respond(planner, s, pose(), pose(1.0), frame_id="map", horizon=2.0, now_ns=5 * SEC)
    assert not out.ok and out.path.poses == [] and out.controls.points == []
    assert out.message == "max iterations: no convergence within 1 iterations"
    assert out.values["iterations"] == 3


def test_respond_turns_invalid_requests_into_failures(systems):
    s = systems["unicycle"]
    planner = FakePlanner(s, error=InvalidRequest("start.v", "violates the constraints"))
    out = requests.respond(planner, s, pose(), pose(1.0), frame_id="map", horizon=2.0, now_ns=5 * SEC)
    assert (out.ok, out.status, out.values["field"]) == (False, "invalid request", "start.v")
    assert out.message == "invalid request: start.v: violates the constraints"
    # A refused frame never reaches the planner.
    out = requests.respond(planner, s, pose(frame="odom"), pose(1.0), frame_id="map", horizon=2.0, now_ns=5 * SEC)
    assert out.values["field"] == "start.header.frame_id" and len(planner.calls) == 1
    assert out.path.header.frame_id == "map" and messages.stamp_to_ns(out.path.header.stamp) == 5 * SEC


def test_respond_plans_a_goal_heading_the_short_way_round(systems):
    # A quaternion carries no turn count: yaw 3.0 to yaw -3.0 is a turn of 0.28 rad.
    from vi_planner.core import BoundaryState, Planner

    s = systems["unicycle"]
    planner = Planner(s, 50)
    out = requests.respond(planner, s, pose(yaw=3.0), pose(-1.0, yaw=-3.0), frame_id="map", horizon=2.0,
                     now_ns=5 * SEC, warm_start=False)
    assert out.ok, out.message
    ref = Planner(s, 50).solve(BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, 2 * math.pi - 3.0]), 2.0)
    assert out.values["cost"] == pytest.approx(ref.cost, rel=1e-9)
    _, xyz, yaw = messages.path_arrays(out.path)
    assert_allclose(yaw, np.angle(np.exp(1j * ref.path_q[:, 2])), atol=1e-9)
    assert_allclose(xyz[:, :2], ref.path_q[:, :2], atol=1e-9)
    assert "planned as" in out.message


def test_a_failure_message_names_its_status_once(systems):
    """The core's "solver failed: ..." messages already begin with the status: the
    node's message does not repeat it."""
    from vi_planner.core import Planner, PlannerOptions

    s = systems["bicycle"]
    planner = Planner(s, 60, PlannerOptions(method="newton", max_iterations=1000, time_limit=600.0))
    goal = pose(-0.3133, 0.8819, 0.0, -0.3586)  # needs the steering angle near pi/2
    out = requests.respond(planner, s, pose(), goal, frame_id="map", horizon=3.0, now_ns=5 * SEC)
    assert out.status == "solver failed"
    assert out.message.startswith("solver failed: Newton converged neither"), out.message
    assert out.message.count("solver failed") == 1, out.message
