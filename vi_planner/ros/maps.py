"""The node's map: where it comes from, and one request planned in it.

- :func:`grid_from_message`: a ``nav_msgs/OccupancyGrid`` (from the topic or a run log)
  as a :class:`vi_planner.maps.OccupancyGrid`; a map in a frame other than ``frame_id``
  is refused with the reason.
- :func:`message_from_grid`: the other way (a map file, logged as the message).
- :class:`MapSource` (node side): loads ``map_yaml`` at start-up and subscribes to
  ``map_topic`` reliable + transient local, as map_server publishes; when that
  subscription reports a publisher it cannot match (volatile or best effort), it adds a
  reliable + volatile or a best effort + volatile one, each at most once
  (:data:`vi_planner.ros.qos.MAP_SUBSCRIPTIONS`, :func:`extra_map_subscriptions`), so
  that a publisher of any reliability and durability reaches the node and a latched map
  arrives once when no other publisher needs more.  A map that arrives through several of
  them, or repeats the map in use, is dropped before it is prepared
  (:func:`sample_identity`, :func:`map_key`).  Each map message is prepared
  (distance field, solver distance function, solver) by a worker thread, off the request
  path, and swapped in between requests: a request takes the current map when it starts
  and keeps it to the end, so a new map never stalls it.
- :func:`respond_in_map`: one GetPlan request in a map, with the node's request rules
  (:func:`vi_planner.ros.requests.plan_request`), used by the node and by
  ``vi-planner replay``.
"""
from __future__ import annotations

import collections
import hashlib
import math
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from vi_planner.core import Inequalities, InequalityStructure, InvalidRequest
from vi_planner.core.options import LIMITS
from vi_planner.core.result import INVALID_REQUEST
from vi_planner.maps import MapError, OccupancyGrid, load_map
from vi_planner.maps.memory import available_memory, too_large
from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap
from vi_planner.ros import map_params, messages, requests

#: Status key/values of a request planned in a map ("" when not applicable).
MAP_STATUS_KEYS = (
    "map", "map_stamp_ns", "map_size", "map_digest", "min_clearance", "inequality_residual",
    "seed_length", "search_time", "map_refused",
)
#: Topic (under the node's name) of the map in a run log.
LOG_TOPIC = "map"
#: How a map source's error starts when no map could arrive (a publisher's QoS matches
#: none of the node's subscriptions), rather than one was refused.
INCOMPATIBLE_QOS = "incompatible QoS: "
#: Sample identities remembered to drop a map that arrives through several subscriptions.
SEEN_SAMPLES = 16


class MapRefused(ValueError):
    """A map message the node does not use; ``str()`` is the reason."""


def grid_from_message(msg: Any, frame_id: str) -> OccupancyGrid:
    """nav_msgs/OccupancyGrid (rclpy or decoded from a log) -> OccupancyGrid, or MapRefused."""
    frame = str(msg.header.frame_id)
    if not same_frame(frame, frame_id):
        raise MapRefused(f"map in frame {frame[:64]!r} refused: the node plans in frame_id {frame_id!r} and "
                         "does no TF lookup; publish the map in that frame or set frame_id")
    info = msg.info
    o = info.origin
    try:
        return OccupancyGrid.from_msg_fields(
            np.asarray(msg.data, dtype=np.int8), int(info.width), int(info.height), float(info.resolution),
            (o.position.x, o.position.y, o.position.z),
            (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w), frame,
        )
    except MapError as exc:
        raise MapRefused(f"map refused: {exc}") from None


def message_from_grid(grid: OccupancyGrid, stamp_ns: int = 0):
    """OccupancyGrid -> nav_msgs/OccupancyGrid (for a map file: logged like a topic's map)."""
    from nav_msgs.msg import OccupancyGrid as GridMsg

    msg = GridMsg()
    msg.header.frame_id = grid.frame_id
    msg.header.stamp = messages.ns_to_stamp(stamp_ns)
    msg.info.resolution = float(grid.resolution)
    msg.info.width, msg.info.height = int(grid.width), int(grid.height)
    msg.info.origin.position.x, msg.info.origin.position.y = (float(v) for v in grid.origin[:2])
    msg.info.origin.orientation.w = 1.0
    msg.data = np.asarray(grid.data, np.int8).ravel().tolist()
    return msg


def settings_from_values(values: Mapping[str, Any]) -> MapSettings:
    return MapSettings(
        footprint=map_params.footprint_circles(values), clearance=float(values["clearance"]),
        bounds=map_params.bounds(values), horizon_mode=str(values["horizon_mode"]),
        cruise_speed=float(values["cruise_speed"]),
    )


def check_memory(grid: OccupancyGrid, available: int | None) -> None:
    """MapRefused when preparing ``grid`` would need more memory than ``available``
    (bytes; None: not checked): a map too large for the machine is refused with the
    reason instead of ending the node out of memory."""
    why = too_large(grid.width, grid.height, available)
    if why is not None:
        raise MapRefused(f"map refused: {why}; publish a smaller map or a coarser resolution")


def prepare(msg: Any, values: Mapping[str, Any], source: str,
            available: Callable[[], int | None] = available_memory, system: Any = None) -> PreparedMap:
    """The map of ``msg``, with the seed search for the footprint and clearance of
    ``values`` built too (else the first request would build it: 3.5 s and 2.2 GB on a
    mostly free 4000 x 4000 map, past any time limit), in the local frame that ``system``
    plans in (:meth:`PreparedMap.local_offset`; the map's own frame without a system).
    ``available()``: the memory (bytes) it may take (:func:`check_memory`), by default
    MemAvailable."""
    grid = grid_from_message(msg, values["frame_id"])
    check_memory(grid, available())
    prepared = PreparedMap(grid, unknown_is_obstacle=bool(values["unknown_is_obstacle"]),
                           occupied_threshold=int(values["occupied_threshold"]),
                           stamp_ns=messages.stamp_to_ns(msg.header.stamp), source=source)
    try:
        settings = MapSettings(footprint=map_params.footprint_circles(values), clearance=float(values["clearance"]))
    except InvalidRequest:  # (a request refuses it, naming the field)
        return prepared
    frame = prepared.frame(prepared.local_offset(system)) if system is not None else prepared.frame()
    frame.search(settings.enclosing_radius + settings.clearance).build_graph()
    return prepared


def extra_map_subscriptions(subscription: int, policy: str, publishers: int = 1) -> tuple[int, ...]:
    """The map subscriptions to add (indices in :data:`vi_planner.ros.qos.MAP_SUBSCRIPTIONS`)
    when subscription ``subscription`` reports ``publishers`` new publishers it cannot
    match, ``policy`` (a ``QoSPolicyKind`` name) the last one's mismatch.  The latched
    subscription's DURABILITY: reliable + volatile (a volatile reliable publisher, whose
    large maps keep their retransmissions); its RELIABILITY: best effort + volatile; both
    for another policy, or when several publishers were found at once (the event names the
    last one's policy only).  The reliable + volatile one's: best effort + volatile.  The
    best effort + volatile one's: none is left (the caller reports the publisher)."""
    if subscription == 0:
        if publishers <= 1 and policy == "DURABILITY":
            return (1,)
        if publishers <= 1 and policy == "RELIABILITY":
            return (2,)
        return (1, 2)
    return (2,) if subscription == 1 else ()


def qos_name(qos) -> str:
    """'reliable + transient local', 'best effort + volatile', ... for a QoS profile."""
    return " + ".join(p.name.lower().replace("_", " ") for p in (qos.reliability, qos.durability))


def sample_identity(info: Mapping[str, int]) -> tuple[int, int] | None:
    """The publisher's identity of one received sample, from rclpy's message info: its
    source timestamp and publication sequence number, the same for every subscription
    that receives it (None where the rmw gives no source timestamp)."""
    stamp = int(info.get("source_timestamp", 0))
    return (stamp, int(info.get("publication_sequence_number", 0))) if stamp > 0 else None


def map_key(msg: Any) -> bytes:
    """SHA-256 of a map message's header, info and cells: equal for the same map (the same
    stamp, frame, geometry and cells), whichever subscription or publication it came by."""
    info, o = msg.info, msg.info.origin
    h = hashlib.sha256(repr((
        msg.header.stamp.sec, msg.header.stamp.nanosec, str(msg.header.frame_id),
        info.map_load_time.sec, info.map_load_time.nanosec, float(info.resolution), int(info.width),
        int(info.height), o.position.x, o.position.y, o.position.z,
        o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)).encode())
    try:
        h.update(memoryview(msg.data))  # rclpy: array.array('b'), no copy
    except TypeError:  # a list (a message built in Python)
        h.update(np.asarray(msg.data, dtype=np.int8).tobytes())
    return h.digest()


@dataclass
class CurrentMap:
    """A prepared map with its message (logged with each request) and its solvers."""

    prepared: PreparedMap
    msg: Any
    solvers: dict  # id(planner) -> MapPlanner
    previous: Any = None  # the last solved (start q, goal q, PlanResult), for a warm start

    def solver(self, planner) -> MapPlanner:
        mp = self.solvers.get(id(planner))
        if mp is None or mp.planner is not planner:
            self.solvers.clear()  # solvers of an older planner are not needed again
            self.previous = None
            mp = self.solvers[id(planner)] = MapPlanner(planner, self.prepared)
        return mp


class MapSource:
    """The node's map (module docstring).  ``planner`` returns the node's current planner,
    for which the worker builds the map's solver ahead of the first request."""

    def __init__(self, node, values: Mapping[str, Any], planner: Callable[[], Any]):
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup

        self._node, self._values, self._planner = node, dict(values), planner
        self._lock = threading.Lock()
        self._current: CurrentMap | None = None
        self.error = ""  # why the latest map message was refused ("" when none was)
        self.prepared = 0  # maps prepared (or refused) so far, the map file included
        self._pending = None
        self._wake = threading.Condition()
        # (under _wake) what drops a map before it is prepared: the identities of the
        # samples received lately, and the keys of the waiting map and of the latest one
        # taken (None once it was refused or the parameters changed: its next publication
        # is prepared).
        self._seen: collections.deque = collections.deque(maxlen=SEEN_SAMPLES)
        self._pending_key: bytes | None = None
        self._taken_key: bytes | None = None
        self._closed = False
        self.topic = ""
        if values["map_yaml"]:
            grid = load_map(values["map_yaml"], frame_id=values["frame_id"])  # MapError: StartupError upstream
            msg = message_from_grid(grid)
            self._install(msg, f"file {values['map_yaml']}")
        self._worker = threading.Thread(target=self._work, name="vi_planner_map", daemon=True)
        self._worker.start()
        self._subs: dict[int, Any] = {}  # index in MAP_SUBSCRIPTIONS -> subscription
        self._subs_lock = threading.Lock()
        self._group = MutuallyExclusiveCallbackGroup()  # (one map or event callback at a time)
        self.incompatible = ""  # why a publisher on map_topic cannot reach the node ("" if none was seen)
        if values["map_topic"]:
            self._subscribe(0)
            self.topic = self._subs[0].topic_name

    def _subscribe(self, k: int, reason: str = "") -> None:
        """Subscribe to map_topic with ``MAP_SUBSCRIPTIONS[k]`` unless that subscription
        exists.  Called from the event callbacks too, on an executor thread: rclpy's
        create_subscription adds the subscription and its event handlers to the node's
        lists (which the executor re-reads for every wait) and wakes the executor; the
        callback group only records it, so the group's running callback is no obstacle."""
        from nav_msgs.msg import OccupancyGrid as GridMsg
        from rclpy.event_handler import SubscriptionEventCallbacks

        from vi_planner.ros.qos import MAP_SUBSCRIPTIONS

        with self._subs_lock:
            if k in self._subs or self._closed:
                return
            qos = MAP_SUBSCRIPTIONS[k]
            # A publisher a subscription cannot match brings in a laxer one; only the
            # laxest one's (best effort + volatile, which every publisher with ROS's
            # policies matches) means maps that cannot arrive.  (Own callbacks: rclpy's
            # default warning would name every volatile or best-effort map publisher.)
            on_incompatible = (self._on_incompatible_qos if k == len(MAP_SUBSCRIPTIONS) - 1
                               else lambda event: self._on_unmatched_publisher(k, event))
            try:
                self._subs[k] = self._node.create_subscription(
                    GridMsg, self._values["map_topic"], self.receive, qos, callback_group=self._group,
                    event_callbacks=SubscriptionEventCallbacks(incompatible_qos=on_incompatible))
            except Exception as exc:  # noqa: BLE001 - from an event callback: the executor must go on
                if not self._subs:
                    raise  # (at start-up: the node's error)
                self._node.get_logger().warning(f"map on {self.topic}: cannot subscribe {qos_name(qos)}: {exc}")
                return
        if reason:
            self._node.get_logger().info(f"map on {self.topic}: {reason}; subscribed {qos_name(qos)} too")

    def _on_unmatched_publisher(self, k: int, event) -> None:
        """Subscription ``k`` found a publisher on the map topic whose QoS it cannot match:
        add the subscriptions that can (:func:`extra_map_subscriptions`)."""
        from vi_planner.ros.qos import MAP_SUBSCRIPTIONS

        policy, n = policy_name(event.last_policy_kind), event.total_count_change
        found = (f"a publisher the {qos_name(MAP_SUBSCRIPTIONS[k])} subscription cannot match ({policy})" if n <= 1 else
                 f"{n} publishers the {qos_name(MAP_SUBSCRIPTIONS[k])} subscription cannot match (the last: {policy})")
        for extra in extra_map_subscriptions(k, policy, n):
            self._subscribe(extra, found)

    @property
    def enabled(self) -> bool:
        return bool(self._values["map_topic"] or self._values["map_yaml"])

    def set_values(self, values: Mapping[str, Any]) -> None:
        """The node's parameters changed: the next map message is prepared with these
        (its frame checked against this frame_id, the seed search of this footprint)."""
        with self._lock:
            changed, self._values = dict(values) != self._values, dict(values)
        if changed:  # the map in use, published again, is prepared again with these values
            with self._wake:
                self._taken_key = None

    def current(self) -> CurrentMap | None:
        with self._lock:
            return self._current

    def snapshot(self) -> tuple[CurrentMap | None, str]:
        """(the current map, why the latest map message was refused or ""), read together;
        before the first map, the reason may be a publisher whose QoS does not match."""
        with self._lock:
            return self._current, self.error or (self.incompatible if self._current is None else "")

    def _on_incompatible_qos(self, event) -> None:
        """A publisher on the map topic that not even the best-effort, volatile subscription
        matches (with ROS's reliability, durability, deadline and liveliness policies none
        does): its maps never arrive; requests waiting for a map say so."""
        policy = policy_name(event.last_policy_kind)
        text = (f"{INCOMPATIBLE_QOS}a publisher on {self.topic} offers a QoS none of the node's subscriptions can "
                f"receive from ({policy} does not match: the node subscribes reliable + transient local, reliable + "
                f"volatile and best effort + volatile, with the default deadline and liveliness); publish the map "
                f"with the default {policy.lower()} policy")
        with self._lock:
            self.incompatible = text
        self._node.get_logger().warning(text)

    def receive(self, msg, info) -> bool:
        """One map sample from any of the subscriptions (``info``: rclpy's message info):
        dropped if the same sample came by another one, however late, or if it is the map
        waiting or the latest one taken; otherwise it replaces the waiting map (only the
        newest waiting map matters).  True when it was taken for preparation."""
        identity = sample_identity(info)
        with self._wake:
            if identity is not None:
                if identity in self._seen:
                    return False
                self._seen.append(identity)
        key = map_key(msg)  # (outside the lock: the worker takes maps meanwhile)
        with self._wake:
            if key == self._pending_key or key == self._taken_key:
                return False
            self._pending, self._pending_key = msg, key
            self._wake.notify()
        return True

    def _work(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                msg, key, self._pending, self._pending_key = self._pending, self._pending_key, None, None
                self._taken_key = key
            try:
                self._install(msg, f"topic {self.topic}")
            except Exception as exc:  # noqa: BLE001 - keep the old map, say why
                with self._wake:  # (its next publication is tried again: the memory may be there then)
                    if self._taken_key == key:
                        self._taken_key = None
                with self._lock:
                    self.error = str(exc)
                self._node.get_logger().warning(f"map on {self.topic}: {exc}")

    def _install(self, msg, source: str) -> None:
        t0 = time.perf_counter()
        with self._lock:
            values = self._values
        try:
            planner = self._planner()
            prepared = prepare(msg, values, source, system=planner.system)
            current = CurrentMap(prepared, msg, {})
            current.solver(planner)  # built here, not in the first request
        finally:
            with self._lock:
                self.prepared += 1
        with self._lock:
            self._current = current
            self.error = ""
        self._node.get_logger().info(
            f"map from {source}: {prepared.size}, digest {prepared.digest}, ready in "
            f"{time.perf_counter() - t0:.2f} s")

    def close(self) -> None:
        with self._subs_lock, self._wake:  # (and no subscription is added after it)
            self._closed = True
            self._wake.notify()


def policy_name(kind: int) -> str:
    """The ``QoSPolicyKind`` name of an incompatible-QoS event's ``last_policy_kind``."""
    from rclpy.qos import QoSPolicyKind

    try:
        return QoSPolicyKind(kind).name
    except ValueError:
        return str(kind)


def map_values(current: CurrentMap | None, source_error: str = "") -> dict[str, Any]:
    values = {k: "" for k in MAP_STATUS_KEYS}
    if current is None:
        values["map"] = "none" + (f" ({source_error})" if source_error else "")
        return values
    p = current.prepared
    values.update(map=f"{p.source} {p.digest}", map_stamp_ns=p.stamp_ns, map_size=p.size, map_digest=p.digest)
    return values


def same_frame(a: str, b: str) -> bool:
    return a.lstrip("/") == b.lstrip("/")


def check_frame(current: CurrentMap, frame_id: str) -> None:
    """InvalidRequest("map") when the current map is not in ``frame_id`` (the parameter
    changed at run time after the map arrived): its obstacles would be read in the
    wrong frame."""
    map_frame = current.prepared.grid.frame_id
    if not same_frame(map_frame, frame_id):
        raise InvalidRequest(
            "map", f"the current map ({current.prepared.source}, stamp {current.prepared.stamp_ns} ns) is in frame "
            f"{map_frame[:64]!r}, and the node now plans in frame_id {frame_id[:64]!r} (no TF lookup); publish the "
            f"map in {frame_id[:64]!r}, or set frame_id back to {map_frame[:64]!r}")


def where_in_map(grid: OccupancyGrid, x: float, y: float, values: Mapping[str, Any]) -> str:
    """For a start or goal the map refused: "" if its cell is free, else a note that it
    lies outside the map (and the map's extent), or in an unknown or occupied cell."""
    x0, x1, y0, y1 = grid.extent
    if not (x0 <= x < x1 and y0 <= y < y1):
        unknown = ("the outside counts as an obstacle (unknown_is_obstacle is true)" if values["unknown_is_obstacle"]
                   else "the map's obstacles are too close")
        return (f" (the pose is outside the map, which covers x in [{x0:.6g}, {x1:.6g}] m and y in "
                f"[{y0:.6g}, {y1:.6g}] m of frame {grid.frame_id[:64]!r}; {unknown})")
    rows, cols = grid.cell_of([[x, y]])
    value = int(grid.data[min(int(rows[0]), grid.height - 1), min(int(cols[0]), grid.width - 1)])
    if value < 0 and values["unknown_is_obstacle"]:
        return " (the pose is in an unknown cell (-1): unknown cells are obstacles while unknown_is_obstacle is true)"
    if value >= int(values["occupied_threshold"]):
        return f" (the pose is in an occupied cell: value {value} >= occupied_threshold {values['occupied_threshold']})"
    return ""


def footprint_fits(grid: OccupancyGrid, settings: MapSettings) -> str:
    """For a start or goal the map refused: "" if the disc enclosing the footprint, with
    the clearance, fits in the map, else a note that no pose can be clear."""
    x0, x1, y0, y1 = grid.extent
    diameter = 2.0 * (settings.enclosing_radius + settings.clearance)
    if diameter <= min(x1 - x0, y1 - y0):
        return ""
    return (f" (the footprint with its clearance is {diameter:.6g} m across, wider than the map, "
            f"{x1 - x0:.6g} x {y1 - y0:.6g} m: no pose is clear; check the footprint and clearance parameters)")


def _moved_little(previous, q0, qT) -> bool:
    """The warm-start rule of the planner: start and goal each moved by less than half the
    start-goal distance."""
    if previous is None:
        return False
    p0, pT, _ = previous
    d = max(float(np.linalg.norm(qT[:2] - q0[:2])), 1e-9)
    return float(np.linalg.norm(p0[:2] - q0[:2])) < 0.5 * d and float(np.linalg.norm(pT[:2] - qT[:2])) < 0.5 * d


def respond_in_map(
    current: CurrentMap, planner: Any, system: Any, start: Any, goal: Any, *, values: Mapping[str, Any],
    now_ns: int, odometry: Any = None, odometry_received_ns: int | None = None, odom_topic: str = "odom",
    warm_start: bool = True,
) -> requests.Outcome:
    """One GetPlan request planned in ``current`` (the node's rules, then
    :meth:`MapPlanner.plan`).  Never raises for bad input (an InvalidRequest becomes a
    refused outcome naming the field); the caller holds the planner's lock."""
    frame_id = values["frame_id"]
    out: dict[str, Any] = {k: "" for k in requests.STATUS_KEYS}
    out.update(system=system.name, steps=getattr(planner, "steps", ""))
    out.update(map_values(current))
    try:
        t_start = messages.check_stamp(start.header.stamp, "start.header.stamp")
    except InvalidRequest:
        t_start = 0
    fallback_ns = t_start if t_start > 0 else int(now_ns)
    request = settings = None

    def refused(status: str, message: str, field: str, start_ns: int, result=None):
        out.update(status=status, field=field, plan_start_ns=start_ns)
        return requests.failed_outcome(system, frame_id, start_ns, status, message, out, request, result)

    try:
        request = requests.plan_request(
            system, start, goal, frame_id=frame_id, horizon=values["horizon"], now_ns=now_ns,
            odometry=odometry, odometry_received_ns=odometry_received_ns,
            odom_max_age=values["odom_max_age"], odom_topic=odom_topic,
            odom_future_tolerance=values["odom_future_tolerance"],
        )
        settings = settings_from_values(values)
        check_frame(current, frame_id)
        solver = current.solver(planner)
        from_path = request.horizon_source == "parameter" and settings.horizon_mode == "path"
        q0, qT = np.asarray(request.start.q, float), np.asarray(request.goal.q, float)
        previous = None
        if warm_start and current.previous is not None and _moved_little(current.previous, q0, qT):
            previous = current.previous[2]
        plan = solver.plan(request.start, request.goal, None if from_path else request.horizon, settings,
                           previous=previous)
    except InvalidRequest as exc:
        note = ""
        if exc.field in ("start", "goal") and request is not None:
            q = (request.start if exc.field == "start" else request.goal).q
            pc = system.pose_coordinates
            note = where_in_map(current.prepared.grid, float(q[pc["x"]]), float(q[pc["y"]]), values)
            if settings is not None:
                note += footprint_fits(current.prepared.grid, settings)
        return refused(INVALID_REQUEST, f"{INVALID_REQUEST}: {exc}{note}", exc.field,
                       request.start_ns if request is not None else fallback_ns)
    out.update(start_source=request.start_source, horizon_source="path" if from_path else request.horizon_source,
               search_time=float(plan.timings.get("search", math.nan)))
    if plan.seed is not None:
        out["seed_length"] = float(plan.seed.length)
    if math.isfinite(plan.horizon):
        out["horizon"] = float(plan.horizon)
    if plan.result is None:  # no path (its reason starts "no path: "), or the search used the time limit
        current.previous = None
        message = plan.message if plan.message.startswith(f"{plan.status}:") else f"{plan.status}: {plan.message}"
        return refused(plan.status, message, "", request.start_ns)
    result = plan.result
    out.update(messages.result_values(result), plan_start_ns=request.start_ns,
               min_clearance=float(plan.min_clearance),
               inequality_residual=float(getattr(result, "inequality_residual", math.nan)))
    out["status"] = plan.status
    if plan.success:
        current.previous = (q0, qT, result)
        return requests.Outcome(
            ok=True, status=plan.status, message=plan.message, values=out,
            path=messages.path_message(system, result, frame_id, request.start_ns),
            controls=messages.controls_message(system, result, frame_id, request.start_ns),
            request=request, result=result)
    current.previous = None
    return refused(plan.status, f"{plan.status}: {plan.message}", "", request.start_ns, result=result)


def footprint_markers(system: Any, path: Any, values: Mapping[str, Any], every: int = 5):
    """visualization_msgs/MarkerArray: the footprint circles (flat cylinders) at every
    ``every``-th pose of a plan, plus a DELETEALL first so an old plan's markers go."""
    from visualization_msgs.msg import Marker, MarkerArray

    arr = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    arr.markers.append(clear)
    poses = list(path.poses)
    if not poses:
        return arr
    idx = sorted(set(list(range(0, len(poses), max(1, every))) + [len(poses) - 1]))
    circles = map_params.footprint_circles(values)
    mid = 0
    for k in idx:
        p = poses[k].pose
        yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        for bx, by, r in circles:
            m = Marker()
            m.header = path.header
            m.ns, m.id, m.type, m.action = "footprint", mid, Marker.CYLINDER, Marker.ADD
            m.pose.position.x = p.position.x + math.cos(yaw) * bx - math.sin(yaw) * by
            m.pose.position.y = p.position.y + math.sin(yaw) * bx + math.cos(yaw) * by
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = max(2.0 * r, 1e-3)
            m.scale.z = 0.01
            m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.6, 1.0, 0.35
            arr.markers.append(m)
            mid += 1
    return arr


#: Room for the bounds.* parameters in a plan without a map (no obstacles).
FREE_STRUCTURE = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
_BOUNDED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def bounded_planner(planner: Any) -> Any:
    """The planner that keeps the bounds.* parameters without a map: ``planner``'s system,
    steps and options with room for bounds (FREE_STRUCTURE), built at the first bounded
    request for this planner (about 0.4 s; the node's own planner stays as it is: with a
    structure the discrete constraints take the midpoint form), its limits (time_limit,
    tolerance, max_iterations) kept equal to ``planner``'s."""
    found = _BOUNDED.get(planner)
    if found is None:
        found = _BOUNDED[planner] = type(planner)(planner.system, planner.steps, planner.options,
                                                  inequalities=FREE_STRUCTURE)
    limits = {k: getattr(planner.options, k) for k in LIMITS}
    if any(getattr(found.options, k) != v for k, v in limits.items()):
        found.set_limits(**limits)
    return found


def respond(current: CurrentMap | None, planner: Any, system: Any, start: Any, goal: Any, *,
            values: Mapping[str, Any], now_ns: int, odometry: Any = None,
            odometry_received_ns: int | None = None, odom_topic: str = "odom", warm_start: bool = True,
            map_topic: str = "", map_error: str = "") -> requests.Outcome:
    """The node's answer to one request (node and replay): in the current map if there is
    one; before the first map, as ``before_map`` says (refused, or planned without
    obstacles with the status message saying so); without a map source, the free plan.
    The bounds apply in every case (without a map: :func:`bounded_planner`).
    ``map_error``: why the latest map message was refused ("" if it was not); with a
    current map, that map is an older one, and the status says so (key ``map_refused``,
    and a plan's message).  The outcome's ``map_msg`` attribute is the map message it
    planned in (None)."""
    enabled = bool(values["map_topic"] or values["map_yaml"])
    if current is not None:
        outcome = respond_in_map(current, planner, system, start, goal, values=values, now_ns=now_ns,
                                 odometry=odometry, odometry_received_ns=odometry_received_ns,
                                 odom_topic=odom_topic, warm_start=warm_start)
        outcome.map_msg = current.msg
        if map_error:
            outcome.values["map_refused"] = map_error
            if outcome.ok:
                outcome.message += (
                    f" [planned in an older map ({current.prepared.source}, stamp "
                    f"{current.prepared.stamp_ns} ns): the latest map on {map_topic or values['map_topic']} "
                    f"was refused: {map_error}]")
        return outcome
    waiting = f"no map has arrived on {map_topic or values['map_topic']}"
    if map_error.startswith(INCOMPATIBLE_QOS):
        waiting += f" ({map_error})"
    elif map_error:
        waiting += f" (the latest was refused: {map_error})"
    bounds = map_params.bounds(values)
    if enabled and values["before_map"] == "refuse":
        frame_id = values["frame_id"]
        out = {k: "" for k in requests.STATUS_KEYS}
        out.update(map_values(None, map_error), system=system.name, steps=getattr(planner, "steps", ""),
                   status=INVALID_REQUEST, field="map", plan_start_ns=int(now_ns))
        outcome = requests.failed_outcome(
            system, frame_id, int(now_ns), INVALID_REQUEST,
            f"{INVALID_REQUEST}: map: {waiting}; wait for the map (map_server, SLAM), or set "
            "before_map:=plan_free to plan without obstacles until then", out)
    else:
        outcome = requests.respond(
            bounded_planner(planner) if bounds else planner, system, start, goal, frame_id=values["frame_id"],
            horizon=values["horizon"], now_ns=now_ns, odometry=odometry, odometry_received_ns=odometry_received_ns,
            odom_max_age=values["odom_max_age"], odom_topic=odom_topic,
            odom_future_tolerance=values["odom_future_tolerance"], warm_start=warm_start,
            inequalities=Inequalities(bounds=bounds) if bounds else None)
        if enabled:
            outcome.values.update(map_values(None, map_error))
            if outcome.ok:
                outcome.message += f" [planned without obstacles: {waiting} (before_map is plan_free)]"
        if bounds and outcome.result is not None:
            outcome.values["inequality_residual"] = float(outcome.result.inequality_residual)
    outcome.map_msg = None
    return outcome
