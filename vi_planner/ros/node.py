"""vi_planner_node: the core planner behind a nav_msgs/srv/GetPlan service.

Thin glue only: parameters (table in :mod:`vi_planner.ros.params`), the ``~/plan`` service,
latched ``~/path``, ``~/controls`` and ``~/status`` publishers, the odometry
subscription, and one MCAP run log per request (:mod:`vi_planner.runlog`).  Message
rules and numerics live in :mod:`vi_planner.ros.requests`, :mod:`vi_planner.ros.messages` and :mod:`vi_planner.core`.

Concurrency: a MultiThreadedExecutor runs the service and the odometry subscription in
separate callback groups, so odometry keeps arriving while a plan is computed.  The
service group is mutually exclusive (requests are served one at a time) and the planner
is additionally guarded by a lock, because it is not thread-safe and parameter changes
may rebuild it.

After the response: the service callback only plans and builds the response.  Once
the response is sent, one background thread (:class:`vi_planner.runlog.runlog.LogQueue`)
writes the request's run log, then publishes ``~/path``, ``~/controls`` and ``~/status``
(so a status names a file that is already complete, or says why there is none) and
logs one line.  Each status carries the key that lets a caller pick its own status,
path and controls out of the shared topics (:mod:`vi_planner.ros.pairing`).  The queue is bounded (``log_queue_size``): when it is full, the next
request waits (back-pressure).  SIGINT/SIGTERM drain it before the node exits; a
SIGKILL loses at most the logs still queued, and never leaves a partial ``.mcap``.

Run:  ``vi_planner_node --ros-args -p system:=unicycle``  (or ``python -m vi_planner.ros.node``)
"""
from __future__ import annotations

import datetime as dt
import functools
import json
import os
import re
import signal
import sys
import threading
import time
import traceback
import uuid
import warnings
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from nav_msgs.srv import GetPlan
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    NameValidationException,
)
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from vi_planner.ros import messages
from vi_planner.ros import requests
from vi_planner.ros import maps as ros_maps
from vi_planner import runlog
from vi_planner.ros import pairing
from vi_planner.ros import rclpy_compat
from vi_planner.core import InvalidRequest
from vi_planner.ros.params import (
    NODE_NAME,
    PARAMETERS,
    SPECS,
    ParameterError,
    PlannerConfig,
    check_all,
    check_value,
    descriptor,
    unknown_parameter,
)
from vi_planner.ros.qos import PLAN_HISTORY, SERVICE_QOS, STATUS_HISTORY

#: How long a response that Fast DDS could not send (client not matched yet) is retried [s].
RESPONSE_RETRY = 3.0
#: How long the node stays up after its last response before it is destroyed [s].  Fast
#: DDS hands a response to its sending thread; a writer destroyed right after that can
#: take the unsent sample with it (seen under load: SIGINT during a solve, the request
#: answered and logged, and the caller never got the answer).
RESPONSE_LINGER = 1.0
# Parameters rclpy declares on every node; not ours to check.
_RCLPY_OWN = ("use_sim_time", "start_type_description_service")


def _raw_publishing_works() -> bool:
    """True if bytes from runlog.encode deserialize to the same messages in this rmw.

    Then the node publishes those bytes (one encoding serves topic and run log)
    instead of handing rclpy the message object to convert again."""
    from diagnostic_msgs.msg import KeyValue
    from rclpy.serialization import deserialize_message

    path = messages.empty_path("map", 1_700_000_000_123_456_789)
    path.poses = [messages.pose_stamped("odom", 1, 2, 0.5, -1.5, 2.5, 0.0, 0.0, 0.6, 0.8)]
    controls = messages.controls_message(None, None, "map", 5)
    controls.joint_names = ["a", "bc"]
    controls.points = [messages.trajectory_point([1.5, -2.0], 0, 7)]
    status = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="/x", message="é",
                              values=[KeyValue(key="k", value="v")])
    try:
        return all(deserialize_message(runlog.encode(m), type(m)) == m for m in (path, controls, status))
    except Exception:  # noqa: BLE001 - then publish message objects
        return False


class StartupError(Exception):
    """Bad start-up configuration; ``str()`` is the one-line reason."""


def _rclpy_refusal(exc: Exception) -> str:
    """One line for a parameter value rclpy itself refused (its own parameters, such as
    use_sim_time, are declared by the Node constructor)."""
    text = " ".join(str(exc).split())
    typed = re.fullmatch(r"Trying to set parameter '(.+?)' to '(.*)' of type '(\w+)', expecting type '(\w+)': .*", text)
    if typed:
        name, value, got, expected = typed.groups()
        return f"parameter '{name}': must be of type {expected.lower()}, got {got.lower()} {value!r}"
    return text


class PlannerNode(Node):
    def __init__(self, **kwargs):
        try:
            super().__init__(NODE_NAME, **kwargs)
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise StartupError(_rclpy_refusal(exc)) from None
        self._values = self._declare_parameters()
        self.add_pre_set_parameters_callback(self._coerce_parameters)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._values_lock = threading.Lock()
        self._planner_lock = threading.Lock()
        self._pending_planner = None
        self._builds = 1  # planners built (a status value: limits change without a rebuild)
        self._config = PlannerConfig.from_values(self._values)
        try:
            # Built now, not at the first request: that request should not pay for it,
            # and a configuration the core refuses should stop the node at start-up.
            self._system, self._planner = self._config.build()
        except InvalidRequest as exc:
            raise StartupError(f"cannot build the planner: {exc}") from None

        if self._values["map_topic"]:
            self._check_topic_name("map_topic", "'map' or '/robot/map'")
        self._check_topic_name("odom_topic", "'odom' or '/robot/odom'")
        try:  # the map file now; topic maps are prepared by a worker thread as they come
            self._map = ros_maps.MapSource(self, self._values, lambda: self._planner)
        except (InvalidRequest, ros_maps.MapRefused) as exc:
            raise StartupError(f"map_yaml: {exc}") from None
        self._footprints_pub = self.create_publisher(MarkerArray, "~/footprints", PLAN_HISTORY)

        self._run_id = uuid.uuid4().hex[:6]
        self._seq = 0
        self._odom_lock = threading.Lock()
        self._odom = None
        self._odom_received_ns = None
        self._odom_count = 0

        self._path_pub = self.create_publisher(PathMsg, "~/path", PLAN_HISTORY)
        self._controls_pub = self.create_publisher(JointTrajectory, "~/controls", PLAN_HISTORY)
        self._status_pub = self.create_publisher(DiagnosticStatus, "~/status", STATUS_HISTORY)
        # Best effort matches both reliable and best-effort odometry publishers, and only
        # the latest message matters.
        try:
            self._odom_sub = self.create_subscription(
                Odometry, self._values["odom_topic"], self._on_odometry, qos_profile_sensor_data,
                callback_group=MutuallyExclusiveCallbackGroup(),
            )
        except NameValidationException as exc:
            reason = str(exc).splitlines()[0].rstrip(":")
            raise StartupError(
                f"parameter 'odom_topic': {reason} ({self._values['odom_topic']!r}); give a ROS topic "
                "name such as 'odom' or '/robot/odom'") from None
        self._service = self.create_service(
            GetPlan, "~/plan", self._on_plan, callback_group=MutuallyExclusiveCallbackGroup(),
            qos_profile=SERVICE_QOS,
        )
        # Run logs are written by a background thread once the response is sent: the
        # executor calls srv.send_response(response, header) right after _on_plan
        # returns, and this wrapper then opens the gate of that request's log job.
        self._logs = runlog.LogQueue(
            self._values["log_queue_size"],
            on_error=lambda reason: self.get_logger().error(f"after a response: {reason}"),
        )
        self._response_sent = None
        self._last_response = None  # time.monotonic() of the last response sent
        self._unwritten: list[dict] = []  # log thread only
        self._unwritten_count = 0
        self._rclpy_send_response = rclpy_compat.intercept_send_response(self._service, self._send_response)
        self._publish_raw = _raw_publishing_works()
        # .part files a killed node left behind (a live writer finishes within a second).
        runlog.remove_stale_parts(self._log_dir(), older_than=60.0)
        self._names = {
            "node": self.get_fully_qualified_name(),
            "service": self.resolve_service_name("~/plan"),
            "path": self._path_pub.topic_name,
            "controls": self._controls_pub.topic_name,
            "status": self._status_pub.topic_name,
            "odom": self._odom_sub.topic_name,
        }
        self.get_logger().info(
            f"ready: system={self._config.system} steps={self._config.steps} "
            f"service={self._names['service']} odometry={self._names['odom']} "
            f"log_dir={self._log_dir()}"
        )
        self.get_logger().info(f"Newton loop: {self._planner.loop_note}")

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> dict:
        """Check the start-up values, then declare every parameter; StartupError if bad."""
        # Checking the --ros-args / params-file values before declaring (instead of
        # letting declare_parameter pick them up) reports unknown names (typos) and type
        # slips with a one-line reason, and accepts integers for doubles.
        overrides = rclpy_compat.parameter_overrides(self)
        try:
            if overrides is not None:
                values = check_all({
                    name: p.value for name, p in overrides.items()
                    if name not in _RCLPY_OWN and not name.startswith("qos_overrides.")
                })
                for spec in PARAMETERS:
                    self.declare_parameter(spec.name, values[spec.name], descriptor(spec), ignore_override=True)
                return values
            # Without that attribute (another rclpy), let rclpy apply the overrides and
            # check what was declared; unknown names then go unnoticed.
            for spec in PARAMETERS:
                self.declare_parameter(spec.name, spec.default, descriptor(spec))
            return check_all({spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS})
        except ParameterError as exc:
            raise StartupError(str(exc)) from None
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise StartupError(" ".join(str(exc).split())) from None

    def _check_topic_name(self, name: str, example: str) -> None:
        """StartupError naming the parameter when its topic name does not resolve (an
        invalid name, or an unknown substitution such as '{x}')."""
        value = self._values[name]
        try:
            self.resolve_topic_name(value)
        except (RuntimeError, ValueError) as exc:  # rclpy's RCLError
            reason = re.sub(r", at \S+:\d+$", "", str(exc).splitlines()[0]).removeprefix("failed to resolve name: ")
            raise StartupError(f"parameter '{name}': Invalid topic name: {reason} ({value!r}); give a ROS topic "
                               f"name such as {example}") from None

    def set_parameters_atomically(self, parameter_list: list[Parameter]) -> SetParametersResult:
        """rclpy's, with an unknown name refused by name and with the nearest known one
        (rclpy's own refusal lists no name: "undeclared parameter(s): []")."""
        for p in parameter_list:
            if not self.has_parameter(p.name):
                return SetParametersResult(successful=False, reason=str(unknown_parameter(p.name)))
        return super().set_parameters_atomically(parameter_list)

    def _coerce_parameters(self, params: list[Parameter]) -> list[Parameter]:
        # `ros2 param set /vi_planner horizon 3` sends an integer; accept it for doubles.
        out = []
        for p in params:
            spec = SPECS.get(p.name)
            if spec is not None and spec.type is float and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            elif spec is not None and spec.type is list and p.type_ == Parameter.Type.INTEGER_ARRAY:
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """On-set callback: the table's rules, then (if the planner's configuration
        changes) the planner is built right here, so that a configuration the core
        refuses is refused with the core's reason, the old values kept, and no request
        pays for the rebuild inside its time limit."""
        with self._values_lock:
            merged = dict(self._values)
        merged.update({p.name: p.value for p in params if p.name in SPECS})
        try:
            merged = check_all(merged)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        config = PlannerConfig.from_values(merged)
        self._pending_planner = None
        if config != self._config and not config.needs_rebuild(self._config):
            self._pending_planner = (config, None, None)  # new limits for the same planner
        elif config != self._config:
            try:
                self._pending_planner = (config, *config.build())
            except Exception as exc:  # noqa: BLE001 - InvalidRequest, or out of memory
                return SetParametersResult(successful=False, reason=f"cannot build the planner: {exc}")
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        # The checked values, not rclpy's: a double array arrives as array.array('d'),
        # which the run log's parameter record (JSON) cannot hold.
        with self._values_lock:
            self._values.update({p.name: check_value(SPECS[p.name], p.value) for p in params if p.name in SPECS})
            values = dict(self._values)
        if getattr(self, "_map", None) is not None:  # (frame_id and footprint of the next map message)
            self._map.set_values(values)
        pending, self._pending_planner = self._pending_planner, None
        if pending is not None and pending[2] is None:
            with self._planner_lock:  # waits for a solve in progress
                self._set_limits(pending[0])
        elif pending is not None:
            config, system, planner = pending
            with self._planner_lock:  # waits for a solve in progress
                self._config, self._system, self._planner = config, system, planner
            self._builds += 1
            self.get_logger().info(f"parameters changed; planner rebuilt ({config}); Newton loop: {planner.loop_note}")

    def _set_limits(self, config: PlannerConfig) -> None:
        """The planner takes ``config``'s limits in place (planner lock held); only an
        IPOPT fallback whose tolerance or iteration limit changed is built again."""
        self._planner.set_limits(**config.limits())
        self._config = config
        self._planner.warm_up()
        self.get_logger().info(f"parameters changed; planner kept, limits now {config.limits()}")

    def _log_dir(self, values: dict | None = None) -> Path:
        return Path(os.path.abspath(os.path.expanduser((values or self._values)["log_dir"])))

    def _current_planner(self, values: dict):
        """(system, planner) for ``values``; rebuilt only when its configuration changed."""
        config = PlannerConfig.from_values(values)
        if config != self._config and not config.needs_rebuild(self._config):
            self._set_limits(config)
        elif config != self._config:
            self.get_logger().info(f"parameters changed; rebuilding the planner ({config})")
            self._system, self._planner = config.build()
            self.get_logger().info(f"Newton loop: {self._planner.loop_note}")
            self._config = config
            self._builds += 1
        return self._system, self._planner

    # ------------------------------------------------------------------ callbacks
    def _on_odometry(self, msg: Odometry) -> None:
        with self._odom_lock:
            self._odom = msg
            self._odom_received_ns = self.get_clock().now().nanoseconds
            self._odom_count += 1

    def _on_plan(self, request: GetPlan.Request, response: GetPlan.Response) -> GetPlan.Response:
        received_ns = time.time_ns()
        now_ns = self.get_clock().now().nanoseconds
        self._seq += 1
        request_id = f"{self._run_id}-{self._seq:04d}"
        with self._values_lock:
            values = dict(self._values)
        with self._odom_lock:
            odom, odom_received_ns, odom_count = self._odom, self._odom_received_ns, self._odom_count
        odom_requested = request.start.header.frame_id == ""

        log_path = self._log_dir(values) / runlog.log_file_name(dt.datetime.now(dt.timezone.utc), request_id)

        with self._planner_lock:
            try:
                system, planner = self._current_planner(values)
                current_map, map_error = self._map.snapshot()
                outcome = ros_maps.respond(
                    current_map, planner, system, request.start, request.goal, values=values,
                    now_ns=now_ns, odometry=odom, odometry_received_ns=odom_received_ns,
                    odom_topic=self._names["odom"], warm_start=values["warm_start"],
                    map_topic=self._map.topic, map_error=map_error,
                )
            except Exception as exc:  # a bug must cost one request, not the node
                self.get_logger().error(traceback.format_exc())
                outcome = self._internal_error(exc, now_ns, values)
        with self._odom_lock:
            odom_during_plan = self._odom_count - odom_count
        outcome.values.update(
            request_id=request_id, mcap_file=str(log_path), log_error="",
            odometry_during_plan=odom_during_plan, planner_builds=self._builds, maps_prepared=self._map.prepared,
            # The pairing key (vi_planner.ros.pairing): the sequence number is filled in by
            # _send_response, from the request header; the digests by _after_response.
            **{key: "" for key in pairing.KEYS},
        )
        outcome.values[pairing.REQUEST_DIGEST] = pairing.request_digest(request)
        callback_ms = (time.time_ns() - received_ns) * 1e-6
        sent = threading.Event()
        self._response_sent = (sent, outcome.values)
        # The run log, publishing and the node's log line come after the response (the
        # background thread waits for the gate `sent`), off the caller's path.
        # Blocks while log_queue_size jobs are waiting: back-pressure.
        self._logs.submit(functools.partial(
            self._after_response, log_path, request, odom if odom_requested else None, received_ns,
            outcome, values, request_id, now_ns, odom_received_ns, callback_ms,
        ), gate=sent)
        response.plan = outcome.path
        return response

    def _after_response(self, log_path, request, odom, received_ns, outcome, values,
                        request_id, now_ns, odom_received_ns, callback_ms) -> None:
        """Log thread, once the response is sent: write the run log, then publish the
        latched topics and log one line.

        The run log comes first so that the published status is true: once a client has
        the status, the file it names exists (complete); if the file could not be
        written, ``mcap_file`` is empty and the status message and ``log_error`` say
        why.  Only names cached at start-up are used: the node may be shutting down
        (SIGINT) while queued requests are finished."""
        done_ns = time.time_ns()
        names = self._names
        # Each message is CDR-encoded once (the run log's encoder writes the layout the rmw
        # expects) and the same bytes are logged, published and digested for the status.
        encoded = {key: runlog.encode(msg) for key, msg in
                   (("path", outcome.path), ("controls", outcome.controls))}
        outcome.values[pairing.PATH_DIGEST] = pairing.message_digest(outcome.path, encoded["path"])
        outcome.values[pairing.CONTROLS_DIGEST] = pairing.message_digest(outcome.controls, encoded["controls"])
        status = outcome.status_msg(name=names["node"])
        encoded["status"] = runlog.encode(status)
        writer = None
        try:
            writer = runlog.RunLogWriter(log_path)
            self._write_log(writer, request, odom, received_ns, outcome, status, encoded,
                            done_ns, values, request_id, now_ns, odom_received_ns)
        except Exception as exc:  # noqa: BLE001 - the request is answered; report, go on
            if writer is not None:
                writer.abort()
            reason = str(exc) if isinstance(exc, runlog.LogError) else \
                f"cannot write run log {log_path}: {type(exc).__name__}: {exc}"
            # The next log that is written says which ones are missing, and why.
            self._unwritten.append({"request_id": request_id, "file": str(log_path), "reason": reason})
            self._unwritten_count += 1
            del self._unwritten[:-20]
            outcome.values.update(mcap_file="", log_error=reason)
            status = outcome.status_msg(name=names["node"])
            status.message += f" [{reason}]"
            encoded["status"] = runlog.encode(status)
        finally:  # also after a failure: rotation may make room for the next one
            runlog.prune(log_path.parent, values["log_max_files"], values["log_max_bytes"])
        line = (f"request {request_id}: {outcome.message} ({len(outcome.path.poses)} poses, "
                f"{callback_ms:.0f} ms) -> {outcome.values['mcap_file'] or 'no log'}")
        try:
            for key, pub, msg in (("path", self._path_pub, outcome.path),
                                  ("controls", self._controls_pub, outcome.controls),
                                  ("status", self._status_pub, status)):
                pub.publish(encoded[key] if self._publish_raw and encoded[key] is not None else msg)
            if getattr(outcome, "map_msg", None) is not None:
                self._footprints_pub.publish(ros_maps.footprint_markers(self._system, outcome.path, values))
            # Two call sites: an rclpy logger call site must keep one severity.
            if outcome.ok and not outcome.values["log_error"]:
                self.get_logger().info(line)
            else:
                self.get_logger().warning(line + (f" [{outcome.values['log_error']}]"
                                                  if outcome.values["log_error"] else ""))
        except Exception as exc:  # noqa: BLE001 - shutting down: nobody left to publish to
            print(f"vi_planner: {line} (not published: {type(exc).__name__}: {exc})", file=sys.stderr)

    def _write_log(self, writer, request, odom, received_ns, outcome, status, encoded, done_ns,
                   values, request_id, now_ns, odom_received_ns) -> None:
        names = self._names
        writer.add_metadata(runlog.PARAMETERS_RECORD, runlog.encode_parameters(values))
        writer.add_metadata(runlog.REQUEST_RECORD, {
            "request_id": request_id,
            "node": names["node"],
            "now_ns": str(now_ns),
            "odometry_received_ns": "" if odom_received_ns is None else str(odom_received_ns),
            "odom_topic": names["odom"],
            "map_topic": self._map.topic,
            "service": names["service"],
            "solver_method": str(getattr(outcome.result, "method", "")),
            "solver_stats": json.dumps(getattr(outcome.result, "stats", {}) or {}, default=str),
            # Run logs of earlier requests that could not be written (disk full, ...).
            "unwritten_logs": json.dumps({"count": self._unwritten_count, "last": self._unwritten}),
        })
        writer.write(f"{names['node']}/request/start", request.start, received_ns)
        writer.write(f"{names['node']}/request/goal", request.goal, received_ns)
        if odom is not None:
            writer.write(names["odom"], odom, received_ns)
        if getattr(outcome, "map_msg", None) is not None:  # the map it planned in, for replay
            writer.write(f"{names['node']}/{ros_maps.LOG_TOPIC}", outcome.map_msg, received_ns)
        writer.write(names["path"], outcome.path, done_ns, data=encoded["path"])
        writer.write(names["controls"], outcome.controls, done_ns, data=encoded["controls"])
        writer.write(names["status"], status, done_ns, data=encoded["status"])
        writer.close()
        self._unwritten, self._unwritten_count = [], 0

    def _send_response(self, response, header) -> None:
        """Service.send_response, then let the background writer start on this request's log.

        A client that calls right after discovering the service can be unknown to the
        service's response writer for a moment; Fast DDS then sends nothing and rclpy
        only warns ("failed to send response (timeout): client will not receive
        response").  The response is sent again until it goes out, for up to
        RESPONSE_RETRY seconds, so that a new client's first answer is not lost."""
        try:
            deadline = time.monotonic() + RESPONSE_RETRY
            while True:
                # catch_warnings is process-wide, not per thread; at worst another
                # thread's warning is reported here instead of by itself.
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    self._rclpy_send_response(response, header)
                lost = any("failed to send response" in str(w.message) for w in caught)
                for w in caught:
                    if "failed to send response" not in str(w.message):
                        self.get_logger().warning(f"{w.category.__name__}: {w.message}")
                if not lost:
                    break
                if time.monotonic() > deadline:
                    self.get_logger().error(
                        f"a response could not be sent for {RESPONSE_RETRY:g} s: the client is gone "
                        "or was never matched; it will not receive it")
                    break
                time.sleep(0.02)
        finally:
            self._last_response = time.monotonic()
            pending, self._response_sent = self._response_sent, None
            if pending is not None:
                sent, values = pending
                try:
                    values[pairing.REQUEST_SEQUENCE] = rclpy_compat.request_sequence_number(header)
                except rclpy_compat.UnsupportedRclpy as exc:  # callers then cannot pair: say why
                    self.get_logger().error(f"status without request_sequence: {exc}")
                sent.set()

    def finish_logs(self, timeout: float) -> bool:
        """Write every run log still queued (SIGINT/SIGTERM path); False on timeout."""
        return self._logs.close(timeout)

    def linger(self, seconds: float = RESPONSE_LINGER) -> None:
        """Wait until the last response is ``seconds`` old, so that it leaves the
        process before the service is destroyed (SIGINT/SIGTERM path)."""
        if self._last_response is not None:
            time.sleep(max(0.0, self._last_response + seconds - time.monotonic()))

    def _internal_error(self, exc: Exception, now_ns: int, values: dict) -> requests.Outcome:
        frame_id = values["frame_id"]
        outcome_values = {k: "" for k in requests.STATUS_KEYS}
        outcome_values.update(system=values["system"], status="internal error", plan_start_ns=now_ns)
        return requests.failed_outcome(None, frame_id, now_ns, "internal error",
                                       f"internal error: {type(exc).__name__}: {exc} (see the node's log)",
                                       outcome_values)


def _spin(executor, stop: threading.Event, errors: list) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except BaseException as exc:  # reported by main(), which then exits 1
        errors.append(exc)
    finally:
        stop.set()


def _init_rclpy(args) -> str | None:
    """Start rclpy with ``args``; None, or the one-line reason rcl refused them (a
    malformed ``--ros-args`` rule, a params file that cannot be read)."""
    # rcl logs its own "Failed to parse global arguments" line before it raises: that
    # line is kept back so that the reason is the only line.
    rcl_logger = rclpy.logging.get_logger("rcl")
    rcl_logger.set_level(rclpy.logging.LoggingSeverity.FATAL)
    try:
        # rclpy's own signal handler shuts the context down from a thread of its own
        # while main() destroys the node, which now and then crashes (SIGSEGV in
        # destroy_node). A Python handler that only sets an event keeps the shutdown in
        # one thread and order.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:  # rclpy's RCLError
        text = re.sub(r", at \S+:\d+", "", str(exc)).removeprefix("failed to initialize rcl: ")
        text = text.replace(". Error: error not set", "")
        return (f"{' '.join(text.split())}; see the --ros-args syntax "
                "(-p NAME:=VALUE, -r FROM:=TO, --params-file FILE)")
    finally:
        rcl_logger.set_level(rclpy.logging.LoggingSeverity.UNSET)
    return None


def main(argv=None) -> int:
    """Console script ``vi_planner_node``; exit code 1 with a one-line reason on bad config.

    SIGINT and SIGTERM stop the node cleanly (exit code 0): the executor stops taking new
    work, a request being solved is finished and logged, then the node and the context
    are shut down, in that order.
    """
    reason = _init_rclpy(argv if argv is not None else sys.argv)
    if reason is not None:
        print(f"vi_planner: bad command line: {reason}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = executor = spinner = None
    errors: list = []
    try:
        try:
            node = PlannerNode()
        except StartupError as exc:
            print(f"vi_planner: bad configuration: {' '.join(str(exc).split())}", file=sys.stderr)
            return 1
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor, stop, errors), name="vi_planner_spin")
        spinner.start()
        while not stop.wait(0.5):
            pass
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Order matters: executor first, then the node, then the context.
        if executor is not None:
            executor.shutdown()
            if spinner is not None:
                spinner.join()
            # Executor.shutdown() of rclpy 7 returns without waiting for running callbacks;
            # wait for them (a solve is bounded by time_limit) so that the request in
            # flight is answered and logged before its node goes away.
            rclpy_compat.wait_for_running_callbacks(
                executor, node._values["time_limit"] + 10.0 if node is not None else 10.0)
        if node is not None:
            # Run logs still queued are written before the node goes away.
            if not node.finish_logs(60.0):
                print("vi_planner: run logs still queued after 60 s; giving up on them", file=sys.stderr)
            node.linger()
            node.destroy_node()
        rclpy.try_shutdown()
    if errors:
        print(f"vi_planner: executor stopped: {type(errors[0]).__name__}: {errors[0]}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
