"""The shared harness of the tests and the benchmarks: node processes, the rclpy
fixture, plan clients and the node's parameter services.

Registered as a pytest plugin by ``conftest.py`` (its fixtures are available to every
test module); the benchmarks import it from ``test/`` directly.  Every process started
here inherits the loopback-only discovery and the private ROS domain of the caller's
environment (``conftest.py``, ``scripts/ros_env.sh``).
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "planner.yaml"


# ------------------------------------------------------------------ processes


def ros_arg(value) -> str:
    """A parameter value as ``-p name:=value`` takes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def node_command(namespace: str, params: dict, params_file: Path | None = CONFIG) -> list[str]:
    """``python -m vi_planner.ros.node`` in ``namespace`` with a parameter file and overrides."""
    args = [sys.executable, "-m", "vi_planner.ros.node", "--ros-args", "-r", f"__ns:={namespace}"]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    for k, v in params.items():
        args += ["-p", f"{k}:={ros_arg(v)}"]
    return args


class NodeProcess:
    """vi_planner_node (or ``command``) in its own process; stdout and stderr go to a
    file for diagnosis."""

    def __init__(self, tmp: Path, namespace: str, params: dict, params_file: Path | None = CONFIG,
                 prefix: list[str] | None = None, *, command: list[str] | None = None,
                 env: dict | None = None, cwd: Path | None = None, out: Path | None = None):
        """``prefix``: a command the node is run under (it must exec the rest);
        ``command`` replaces the node's own command line."""
        self.namespace = namespace
        self.name = f"{namespace}/vi_planner" if namespace != "/" else "/vi_planner"
        self.out = out or tmp / f"{namespace.strip('/') or 'root'}.log"
        self.args = command or node_command(namespace, params, params_file)
        self._fh = open(self.out, "ab")
        self.t0_epoch = time.time()
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen([*(prefix or []), *self.args], stdout=self._fh, stderr=subprocess.STDOUT,
                                     env=env, cwd=None if cwd is None else str(cwd))

    def output(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.out.read_text(errors="replace")

    def rss_kib(self) -> tuple[int | None, int | None]:
        """(VmRSS, VmHWM) of the process in KiB, from /proc/<pid>/status."""
        rss = hwm = None
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1])
        except OSError:
            pass
        return rss, hwm

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout``; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._fh.close()
        return self.proc.returncode


def start_and_wait_for_exit(tmp_path, name, params):
    """(exit code, output, non-empty output lines) of a node that is expected to stop."""
    node = NodeProcess(tmp_path, name, params)
    try:
        code = node.proc.wait(60)
    finally:
        node.stop()
    out = node.output()
    return code, out, [line for line in out.splitlines() if line.strip()]


# ------------------------------------------------------------------ rclpy side

# (utility node id, service name) -> client; emptied when the ros fixture ends.
_SERVICE_CLIENTS: dict = {}


@pytest.fixture(scope="module")
def ros():
    """(utility node, list of client nodes); each PlanClient gets a node of its own
    because an rclpy node belongs to one executor at a time."""
    import rclpy

    rclpy.init()
    node = rclpy.create_node("vi_planner_test")
    clients = []
    try:
        yield node, clients
    finally:
        _SERVICE_CLIENTS.clear()
        # Executors first, then the nodes, then the context.
        for c in clients:
            c.destroy()
        for c in clients:
            c.node.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()


def make_client(ros, planner_name):
    """A PlanClient of ``planner_name`` on a node of its own, destroyed with ``ros``."""
    import rclpy

    from vi_planner.ros.client import PlanClient

    _, clients = ros
    client = PlanClient(rclpy.create_node(f"vi_planner_test_client_{len(clients)}"), planner_name)
    clients.append(client)
    return client


def now_ns(ros) -> int:
    return ros[0].get_clock().now().nanoseconds


def set_params(ros, planner_name, **values):
    """SetParameters through the node's real parameter service; [(successful, reason)]."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request()
    for name, value in values.items():
        pv = ParameterValue()
        if isinstance(value, bool):
            pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
        elif isinstance(value, int):
            pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
        elif isinstance(value, float):
            pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
        elif isinstance(value, (list, tuple)):
            pv.type, pv.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, [float(v) for v in value]
        else:
            pv.type, pv.string_value = ParameterType.PARAMETER_STRING, value
        req.parameters.append(ParameterMsg(name=name, value=pv))
    response = node_service(ros, SetParameters, f"{planner_name}/set_parameters", req)
    return [(r.successful, r.reason) for r in response.results]


def node_service(ros, srv_type, name, request, timeout=10.0, attempt=2.0):
    """Call one of a node's services and return the response.

    Fast DDS drops a response when the server has not matched the client's response
    reader within 100 ms (see PlanClient.wait_for_service). A client created just
    before its call can hit that window on a loaded machine, and then waits forever.
    So one client per service is kept for the module, and a request left without an
    answer for ``attempt`` seconds is sent again: every service called here (get,
    set and describe parameters) is idempotent.
    """
    import rclpy

    node, _ = ros
    cli = _SERVICE_CLIENTS.get((id(node), name))
    if cli is None:
        cli = node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout), f"{name} not available within {timeout:g} s"
        _SERVICE_CLIENTS[(id(node), name)] = cli
    deadline, sent = time.monotonic() + timeout, 0
    while (left := deadline - time.monotonic()) > 0:
        future = cli.call_async(request)
        sent += 1
        rclpy.spin_until_future_complete(node, future, timeout_sec=min(attempt, left))
        if future.done():
            if sent > 1:
                warnings.warn(f"{name}: answered after {sent} requests; the first went unanswered", stacklevel=2)
            return future.result()
        cli.remove_pending_request(future)
    raise AssertionError(f"no response from {name} within {timeout:g} s ({sent} requests sent)")
