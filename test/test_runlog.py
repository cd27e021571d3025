"""MCAP run logs: rosbag2 layout, read back by independent readers (mcap, rosbags).

Messages are compared decoded, field by field, never as bytes (rclpy and the
pure-Python CDR encoders pad differently).
"""
import datetime as dt
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from msg_compare import assert_same  # noqa: E402  (test/ is on sys.path)
import yaml
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader as Rosbag2Reader
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from vi_planner import runlog

T0 = 1_700_000_000_000_000_000


def sample_messages():
    path = PathMsg()
    path.header.frame_id = "map"
    path.header.stamp.sec = 1_700_000_000
    for i in range(4):
        p = PoseStamped()
        p.header.frame_id = "map"
        p.header.stamp.sec, p.header.stamp.nanosec = 1_700_000_000, i * 250_000_000
        p.pose.position.x, p.pose.position.y = 0.1 * i, -0.2 * i
        p.pose.orientation.z, p.pose.orientation.w = 0.6, 0.8
        path.poses.append(p)
    traj = JointTrajectory()
    traj.joint_names = ["force", "torque"]
    for i in range(3):
        pt = JointTrajectoryPoint()
        pt.effort = [1.5 * i, -0.25 * i]
        pt.time_from_start.sec, pt.time_from_start.nanosec = 0, (i + 1) * 100_000_000
        traj.points.append(pt)
    status = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="/vi_planner", message="max iterations: …",
                              values=[KeyValue(key="cost", value="1.25"), KeyValue(key="system", value="unicycle")])
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = "map", "base_link"
    odom.pose.pose.position.x = 0.5
    odom.pose.covariance[0] = 0.01
    odom.twist.twist.linear.x = 0.3
    return {"/vi_planner/path": path, "/vi_planner/controls": traj, "/vi_planner/status": status,
            "/odom": odom}


def write_sample(path):
    msgs = sample_messages()
    with runlog.RunLogWriter(path) as w:
        for i, (topic, msg) in enumerate(msgs.items()):
            w.write(topic, msg, T0 + i * 1000)
        w.add_metadata(runlog.PARAMETERS_RECORD, runlog.encode_parameters({"steps": 100, "horizon": 2.0, "system": "unicycle"}))
    return msgs




# ------------------------------------------------------------------ definitions


def test_full_definition_is_rosbag2_style():
    text = runlog.message_definition("nav_msgs/msg/Path")
    share = Path(os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0]) / "share"
    root = (share / "nav_msgs/msg/Path.msg").read_text()
    assert text.startswith(root)
    sep = "\n" + "=" * 80 + "\nMSG: "
    deps = [block.split("\n", 1)[0] for block in text.split(sep)[1:]]
    # Depth first, each dependency once, children of a type in sorted order.
    assert deps == ["geometry_msgs/PoseStamped", "geometry_msgs/Pose", "geometry_msgs/Point",
                    "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"]


def test_type_hash_comes_from_the_installed_description():
    h = runlog.type_hash("nav_msgs/msg/Path")
    assert h.startswith("RIHS01_") and len(h) == len("RIHS01_") + 64
    assert runlog.type_hash("nav_msgs/msg/NoSuchType") == ""


def test_definition_falls_back_to_sys_prefix(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    runlog.message_definition.cache_clear()  # definitions are cached per type
    try:
        assert "MSG: std_msgs/Header" in runlog.message_definition("nav_msgs/msg/Odometry")
    finally:
        runlog.message_definition.cache_clear()


def test_unknown_type_says_where_it_looked():
    with pytest.raises(runlog.LogError) as err:
        runlog.message_definition("no_such_pkg/msg/Thing")
    assert "share/no_such_pkg/msg/Thing.msg" in str(err.value)


def test_byte_fields_become_ints():
    plain = runlog.to_plain(DiagnosticStatus(level=DiagnosticStatus.WARN))
    assert plain["level"] == 1


# ------------------------------------------------------------------ round trips


def test_mcap_reader_with_crc_validation(tmp_path):
    out = tmp_path / "run.mcap"
    msgs = write_sample(out)
    assert not (tmp_path / "run.mcap.part").exists()
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"nav_msgs/msg/Path", "trajectory_msgs/msg/JointTrajectory",
                                "diagnostic_msgs/msg/DiagnosticStatus", "nav_msgs/msg/Odometry"}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert set(qos[0]) == set(runlog.LATCHED_QOS)
            assert ch.metadata["topic_type_hash"] == runlog.type_hash(summary.schemas[ch.schema_id].name)
        seen = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = decoded
        for topic, original in msgs.items():
            assert_same(seen[topic], original, topic)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    bag = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert bag["version"] == 9 and bag["storage_identifier"] == "mcap"
    assert bag["message_count"] == 4
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in bag["topics_with_message_count"]} == \
        {topic: 1 for topic in msgs}
    assert bag["relative_file_paths"] == ["run.mcap"]
    assert meta[runlog.PARAMETERS_RECORD] == {"horizon": "2.0", "steps": "100", "system": '"unicycle"'}


def test_rosbags_reads_the_file_and_checks_type_hashes(tmp_path):
    out = tmp_path / "run.mcap"
    msgs = write_sample(out)
    with Rosbag2Reader(out) as reader:
        assert reader.message_count == 4
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles
            assert qos.durability == QosDurability.TRANSIENT_LOCAL
            assert qos.reliability == QosReliability.RELIABLE and qos.depth == 1
    # AnyReader recomputes each type's RIHS01 hash from the stored definition and raises
    # on a mismatch with topic_type_hash: definitions are complete and consistent.
    with AnyReader([out]) as reader:
        decoded = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
    for topic, original in msgs.items():
        assert_same(decoded[topic], original, topic)


def test_run_log_reader(tmp_path):
    out = tmp_path / "run.mcap"
    msgs = write_sample(out)
    log = runlog.read_run_log(out)
    assert log.profile == "ros2"
    assert log.parameters == {"steps": 100, "horizon": 2.0, "system": "unicycle"}
    assert isinstance(log.parameters["horizon"], float)
    assert log.topic_ending("/status").type_name == "diagnostic_msgs/msg/DiagnosticStatus"
    assert [m.log_time_ns for m in log.messages] == [T0, T0 + 1000, T0 + 2000, T0 + 3000]
    assert_same(log.by_type("nav_msgs/msg/Odometry")[0].message, msgs["/odom"])


def test_corrupt_file_is_reported(tmp_path):
    out = tmp_path / "run.mcap"
    write_sample(out)
    data = bytearray(out.read_bytes())
    data[len(data) // 2] ^= 0xFF
    out.write_bytes(bytes(data))
    with pytest.raises(runlog.LogError) as err:
        runlog.read_run_log(out)
    assert str(out) in str(err.value)


# ------------------------------------------------------------------ files


def test_file_name_is_utc_time_and_request_id():
    when = dt.datetime(2025, 3, 4, 5, 6, 7, 890123, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    assert runlog.log_file_name(when, "ab12-0003") == "20250304T030607.890123Z_ab12-0003.mcap"


def test_unwritable_directory_is_a_log_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(runlog.LogError) as err:
        runlog.RunLogWriter(blocker / "sub" / "run.mcap")
    assert "cannot write run log" in str(err.value) and str(blocker) in str(err.value)


def test_abort_leaves_nothing(tmp_path):
    w = runlog.RunLogWriter(tmp_path / "run.mcap")
    w.write("/vi_planner/status", DiagnosticStatus(), T0)
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_killed_writer_leaves_earlier_files_intact(tmp_path):
    """A process killed while writing its second log: the first stays valid, no .mcap half-file."""
    script = textwrap.dedent(f"""
        import os
        from diagnostic_msgs.msg import DiagnosticStatus
        from vi_planner import runlog
        with runlog.RunLogWriter({str(tmp_path / 'first.mcap')!r}) as w:
            w.write("/s", DiagnosticStatus(message="first"), 1)
        w = runlog.RunLogWriter({str(tmp_path / 'second.mcap')!r})
        w.write("/s", DiagnosticStatus(message="second"), 2)
        os.kill(os.getpid(), 9)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["first.mcap"]
    log = runlog.read_run_log(tmp_path / "first.mcap")
    assert log.messages[0].message.message == "first"


def test_prune_keeps_the_newest(tmp_path):
    names = [f"2025010{i}T000000.000000Z_r-{i:04d}.mcap" for i in range(1, 6)]
    for n in names:
        (tmp_path / n).write_bytes(b"")
    (tmp_path / "other.mcap").write_bytes(b"")  # not a run log name: left alone
    removed = runlog.prune(tmp_path, keep=2)
    assert [p.name for p in removed] == names[:3]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names[3:] + ["other.mcap"])
    assert runlog.prune(tmp_path, keep=0) == []


# ------------------------------------------------------------------ the fast encoder


def random_message(cls, rng, depth=0):
    """An rclpy message of type ``cls`` with random contents: strings of odd lengths
    (unicode too), sequences of 0..3 elements, every primitive type."""
    import importlib

    from rosidl_parser import definition as d

    def value(t):
        if isinstance(t, d.BasicType):
            n = t.typename
            if n == "boolean":
                return bool(rng.integers(2))
            if n == "octet":
                return bytes([int(rng.integers(256))])
            if n in ("float", "double"):
                return float(rng.normal() * 1e3) if n == "double" else float(np.float32(rng.normal()))
            if n == "char":
                raise KeyError(n)
            bits = int("".join(c for c in n if c.isdigit()))
            lo, hi = (0, 2 ** bits) if n.startswith("uint") else (-2 ** (bits - 1), 2 ** (bits - 1))
            return int(rng.integers(lo, hi, dtype=np.int64) if bits < 64 else rng.integers(0, 2 ** 62))
        if isinstance(t, d.AbstractString) and not isinstance(t, d.AbstractWString):
            return "".join(rng.choice(list("ab_☃é\\x7f")) for _ in range(int(rng.integers(0, 7))))
        if isinstance(t, d.NamespacedType):
            return random_message(getattr(importlib.import_module(".".join(t.namespaces)), t.name), rng, depth + 1)
        raise KeyError(type(t).__name__)

    msg = cls()
    for (name, _), t in zip(cls.get_fields_and_field_types().items(), cls.SLOT_TYPES):
        if isinstance(t, d.Array):
            current = getattr(msg, name)
            values = [value(t.value_type) for _ in range(t.size)]
            if isinstance(current, np.ndarray):
                current[:] = values
            else:
                setattr(msg, name, values)
        elif isinstance(t, d.AbstractSequence):
            top = t.maximum_size if isinstance(t, d.BoundedSequence) else 3
            setattr(msg, name, [value(t.value_type) for _ in range(int(rng.integers(0, top + 1)) if depth < 3 else 0)])
        else:
            setattr(msg, name, value(t))
    return msg


def all_message_types():
    import importlib

    out = []
    for pkg in ("std_msgs", "builtin_interfaces", "geometry_msgs", "nav_msgs", "trajectory_msgs",
                "diagnostic_msgs", "sensor_msgs", "shape_msgs", "visualization_msgs"):
        mod = importlib.import_module(f"{pkg}.msg")
        out += [(f"{pkg}/msg/{n}", getattr(mod, n)) for n in sorted(dir(mod))
                if isinstance(getattr(mod, n), type) and hasattr(getattr(mod, n), "get_fields_and_field_types")]
    return out


def test_fast_encoder_writes_mcap_ros2s_bytes():
    """The generated encoder is a speed-up of mcap_ros2's, byte for byte, on every message
    type of the installed common interfaces (random contents, 4 messages each)."""
    rng = np.random.default_rng(11)
    checked = 0
    for type_name, cls in all_message_types():
        fast = runlog.cdr._fast_encoder(type_name)
        if fast is None:  # wstring / char: mcap_ros2's encoder is used for these
            continue
        slow = runlog.typesupport._encoder(type_name)
        for _ in range(4):
            try:
                msg = random_message(cls, rng)
            except KeyError:
                break
            try:
                expected = slow(runlog.to_plain(msg))
            except (TypeError, ValueError):
                continue  # e.g. byte[] as a list of bytes: mcap_ros2 cannot encode it at all
            assert fast(msg) == expected, type_name
            checked += 1
    assert checked > 300


def test_encoded_bytes_are_the_rmw_serialization():
    """The node publishes the encoder's bytes as they are: rclpy must read them back."""
    from rclpy.serialization import deserialize_message

    rng = np.random.default_rng(5)
    for cls in (PathMsg, JointTrajectory, DiagnosticStatus, Odometry, PoseStamped):
        for _ in range(5):
            msg = random_message(cls, rng)
            assert deserialize_message(runlog.encode(msg), cls) == msg, cls.__name__


def test_writer_logs_given_bytes_and_falls_back_for_odd_values(tmp_path):
    msgs = sample_messages()
    out = tmp_path / "run.mcap"
    odd = DiagnosticStatus(message="a number for a string")
    odd._name = 5  # the fast encoder fails on it; mcap_ros2's converts (str(5))
    assert runlog.encode(odd) is None
    with runlog.RunLogWriter(out) as w:
        w.write("/p", msgs["/vi_planner/path"], T0, data=runlog.encode(msgs["/vi_planner/path"]))
        w.write("/s", odd, T0)
    log = runlog.read_run_log(out)
    assert_same(log.by_topic("/p")[0].message, msgs["/vi_planner/path"])
    assert log.by_topic("/s")[0].message.name == "5"


# ------------------------------------------------------------------ background writing


def test_log_queue_runs_jobs_in_order_after_their_gate():
    import threading

    done = []
    q = runlog.LogQueue(maxsize=4)
    gate = threading.Event()
    q.submit(lambda: done.append(1), gate=gate)
    q.submit(lambda: done.append(2))
    assert not q.drain(0.2) and done == []  # job 1 waits for its gate, job 2 behind it
    gate.set()
    assert q.drain(10) and done == [1, 2] and q.pending() == 0


def test_log_queue_applies_back_pressure_and_survives_failures():
    import threading
    import time

    release = threading.Event()
    errors = []
    q = runlog.LogQueue(maxsize=2, on_error=errors.append)
    q.submit(release.wait)  # taken by the thread: blocks it

    def fail():
        raise runlog.LogError("disk full")

    q.submit(fail)
    q.submit(lambda: None)  # the queue (2) is now full
    t0 = time.monotonic()
    blocked = threading.Thread(target=q.submit, args=(lambda: None,))
    blocked.start()
    blocked.join(0.3)
    assert blocked.is_alive(), "submit to a full queue must wait"
    release.set()
    blocked.join(10)
    assert not blocked.is_alive() and q.close(10)
    assert errors == ["disk full"] and q.take_failures() == ["disk full"] and q.take_failures() == []
    assert time.monotonic() - t0 < 10


def test_prune_by_total_size_removes_the_oldest(tmp_path):
    names = [f"2025010{i}T000000.000000Z_r-{i:04d}.mcap" for i in range(1, 7)]
    for n in names:
        (tmp_path / n).write_bytes(b"x" * 100)
    (tmp_path / "notes.mcap").write_bytes(b"x" * 10_000)  # not a run log name: not counted
    removed = runlog.prune(tmp_path, max_bytes=350)
    assert [p.name for p in removed] == names[:3]
    assert runlog.prune(tmp_path, keep=1, max_bytes=10_000) == [tmp_path / names[3], tmp_path / names[4]]
    # The newest log stays even if it alone is over the limit.
    assert runlog.prune(tmp_path, max_bytes=10) == [] and (tmp_path / names[5]).exists()


def test_stale_part_files_are_removed(tmp_path):
    old, fresh = tmp_path / "a.mcap.part", tmp_path / "b.mcap.part"
    old.write_bytes(b"")
    fresh.write_bytes(b"")
    os.utime(old, (0, 0))
    assert runlog.remove_stale_parts(tmp_path, older_than=60) == [old]
    assert fresh.exists() and not old.exists()


# ------------------------------------------------------------------ schemas read back


def test_schema_check_ignores_comments_and_spacing():
    text = runlog.message_definition("nav_msgs/msg/Path")
    plain = "\n".join(" ".join(line.split("#", 1)[0].split()) for line in text.splitlines())
    assert plain != text
    assert runlog.schema_problem("nav_msgs/msg/Path", plain.encode()) is None
    assert runlog.schema_problem("nav_msgs/msg/Path", text.encode()) is None


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("float64 x", "float32 x", "geometry_msgs/Point has 'float32 x', installed 'float64 x'"),
        ("float64 w 1", "float64 ww 1", "geometry_msgs/Quaternion has 'float64 ww 1', installed 'float64 w 1'"),
        ("float64 z\n", "float64 z\nfloat64 t\n", "geometry_msgs/Point has the extra line 'float64 t'"),
        ("MSG: geometry_msgs/Point", "MSG: geometry_msgs/Pointy", "it does not define geometry_msgs/Point"),
    ],
)
def test_schema_check_names_the_difference(old, new, words):
    text = runlog.message_definition("nav_msgs/msg/Path")
    assert old in text
    assert words in runlog.schema_problem("nav_msgs/msg/Path", text.replace(old, new, 1).encode())


def test_reader_refuses_a_schema_that_differs_before_decoding(tmp_path):
    # A file written by the plain mcap writer with Point's fields as float32: the
    # messages decode (to other numbers), so only the schema check can tell.
    from mcap.writer import Writer

    text = runlog.message_definition("nav_msgs/msg/Path")
    msgs = sample_messages()
    good = runlog.encode(msgs["/vi_planner/path"])
    out = tmp_path / "f32.mcap"
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("nav_msgs/msg/Path", "ros2msg", text.replace("float64 x", "float32 x").encode())
        cid = w.register_channel("/vi_planner/path", "cdr", sid, {})
        w.add_message(cid, T0, good, T0)
        w.finish()
    with pytest.raises(runlog.LogError, match=r"channel /vi_planner/path \(nav_msgs/msg/Path\): the schema "
                                                r"differs from the installed definition: geometry_msgs/Point"):
        runlog.read_run_log(out)
    # The same bytes under the installed schema read back as written.
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("nav_msgs/msg/Path", "ros2msg", text.encode())
        cid = w.register_channel("/vi_planner/path", "cdr", sid, {})
        w.add_message(cid, T0, good, T0)
        w.finish()
    (m,) = runlog.read_run_log(out).messages
    assert m.message.poses[1].pose.position.x == pytest.approx(0.1, abs=0)


def test_parameters_that_are_not_json_name_the_parameter(tmp_path):
    out = tmp_path / "p.mcap"
    with runlog.RunLogWriter(out) as w:
        w.add_metadata(runlog.PARAMETERS_RECORD, {"steps": "100", "system": "unicycle"})  # not JSON: unquoted
    log = runlog.read_run_log(out)
    with pytest.raises(runlog.LogError, match="parameter 'system' in the vi_planner/parameters record is not JSON"):
        log.parameters  # noqa: B018  (the property's read is what raises)
