"""``vi-planner replay`` on the run logs committed under test/data/.

The logs were written by vi_planner_node itself (scripts/make_test_logs.py).  If a core
change alters the numerics on purpose, these tests fail until the logs are regenerated:
    .venv/bin/python scripts/make_test_logs.py
"""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from vi_planner import runlog
from vi_planner.tools import replay

DATA = Path(__file__).resolve().parent / "data"
LOGS = sorted(DATA.glob("*.mcap"))
REGENERATE = "logs out of date? regenerate with: .venv/bin/python scripts/make_test_logs.py"


def test_committed_logs_cover_each_system_and_a_failure():
    assert {p.name for p in LOGS} >= {"particle.mcap", "unicycle.mcap", "bicycle.mcap",
                                      "unicycle_odometry.mcap", "failed_max_iterations.mcap",
                                      "refused_wrong_frame.mcap"}
    systems = {runlog.read_run_log(p).parameters["system"] for p in LOGS}
    assert systems == {"particle", "unicycle", "bicycle"}


@pytest.mark.parametrize("log", LOGS, ids=[p.stem for p in LOGS])
def test_committed_log_replays(log, capsys):
    code = replay.main([str(log)])
    out = capsys.readouterr().out
    assert code == 0, f"{out}\n{REGENERATE}"
    assert "agree within tolerance" in out


def test_failed_request_replays_to_the_same_failure(capsys):
    assert replay.main([str(DATA / "failed_max_iterations.mcap")]) == 0
    out = capsys.readouterr().out
    assert out.count("ERROR  max iterations: no convergence within 1 iterations") == 2  # logged and re-solved


def test_odometry_log_holds_the_odometry_used():
    log = runlog.read_run_log(DATA / "unicycle_odometry.mcap")
    (odom,) = log.by_type("nav_msgs/msg/Odometry")
    assert odom.topic == "/unicycle_odometry/odom"
    assert odom.message.twist.twist.linear.x == 0.4
    assert log.topic_ending("/request/start").message.header.frame_id == ""


def rewrite(src: Path, dst: Path, *, schema=None, channel=None, message=None, metadata=None, truncate=None,
            **params):
    """Copy a run log record by record with the mcap writer, changing some logged
    parameters (``params``) or, through the hooks, any record:

    - ``schema(name, data) -> data``; ``channel(topic, metadata) -> metadata`` (None drops
      the channel and its messages);
    - ``message(topic, data) -> list of data`` (empty: the message is dropped);
    - ``metadata(name, values) -> values`` (None drops the record).

    The rosbag2 record's message counts are brought up to date before the metadata hook
    sees it, so a changed message count is not already caught by that record.
    ``truncate``: keep only this fraction of the file's bytes.
    """
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = McapWriter(g)
        w.start(profile="ros2", library="test")
        schemas = {sid: w.register_schema(s.name, s.encoding, schema(s.name, s.data) if schema else s.data)
                   for sid, s in summary.schemas.items()}
        channels, counts = {}, {}
        for cid, c in summary.channels.items():
            meta = channel(c.topic, dict(c.metadata)) if channel else dict(c.metadata)
            if meta is not None:
                channels[cid] = w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], meta)
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            if ch.id not in channels:
                continue
            for i, data in enumerate(message(ch.topic, msg.data) if message else [msg.data]):
                w.add_message(channels[ch.id], msg.log_time, data, msg.publish_time, msg.sequence + i)
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
        for record in reader.iter_metadata():
            values = dict(record.metadata)
            if record.name == runlog.ROSBAG2_RECORD:
                info = json.loads(values["serialized_metadata"])
                info["topics_with_message_count"] = [
                    t for t in info["topics_with_message_count"] if t["topic_metadata"]["name"] in counts]
                for t in info["topics_with_message_count"]:
                    t["message_count"] = counts[t["topic_metadata"]["name"]]
                values["serialized_metadata"] = json.dumps(info)
            if record.name == runlog.PARAMETERS_RECORD:
                values.update(runlog.encode_parameters(params))
            if metadata:
                values = metadata(record.name, values)
            if values is not None:
                w.add_metadata(record.name, values)
        w.finish()
    if truncate is not None:
        dst.write_bytes(dst.read_bytes()[: int(truncate * dst.stat().st_size)])


def _set(record, **changes):
    """A metadata hook: set ``changes`` in the record ``record``."""
    return lambda name, values: {**values, **changes} if name == record else values


def _in_section(section, old, new):
    """A schema hook: replace ``old`` by ``new`` in the ``MSG: section`` part of every
    definition that holds it."""
    def hook(name, data):
        text = data.decode()
        head, sep, rest = text.partition(f"MSG: {section}\n")
        if not sep:
            return data
        body, sep2, tail = rest.partition("\n" + "=" * 80)
        return (head + sep + body.replace(old, new) + sep2 + tail).encode()
    return hook


def _on_topic(suffix, fn):
    return lambda topic, data: fn(data) if topic.endswith(suffix) else [data]


def _bad_utf8(data: bytes) -> list[bytes]:
    # The logged status message is "solved"; the same bytes with an invalid UTF-8 byte.
    i = data.index(b"solved")
    return [data[:i] + b"\xff" + data[i + 1:]]


CORRUPTIONS = {
    # name: (source log, rewrite hooks, words of the one-line error)
    "parameters_not_json": ("unicycle.mcap", {"metadata": _set(runlog.PARAMETERS_RECORD, steps="{100")},
                            "parameter 'steps' in the vi_planner/parameters record is not JSON"),
    "parameter_of_wrong_type": ("unicycle.mcap", {"steps": "many"}, "steps"),
    "parameters_missing": ("unicycle.mcap", {"metadata": lambda n, v: None if n == runlog.PARAMETERS_RECORD else v},
                           "no vi_planner/parameters metadata"),
    "request_missing": ("unicycle.mcap", {"metadata": lambda n, v: None if n == runlog.REQUEST_RECORD else v},
                        "no vi_planner/request metadata"),
    "now_ns_not_a_number": ("unicycle.mcap", {"metadata": _set(runlog.REQUEST_RECORD, now_ns="abc")},
                            "now_ns in the vi_planner/request record: expected an integer number of nanoseconds, got 'abc'"),
    "now_ns_negative": ("unicycle.mcap", {"metadata": _set(runlog.REQUEST_RECORD, now_ns="-1")},
                        "now_ns in the vi_planner/request record: -1 is outside [0, 2^63) nanoseconds"),
    "now_ns_beyond_int64": ("unicycle.mcap", {"metadata": _set(runlog.REQUEST_RECORD, now_ns="9" * 30)},
                            "now_ns in the vi_planner/request record: " + "9" * 30 + " is outside [0, 2^63)"),
    "now_ns_missing": ("unicycle.mcap", {"metadata": lambda n, v: (
        {k: x for k, x in v.items() if k != "now_ns"} if n == runlog.REQUEST_RECORD else v)},
        "now_ns in the vi_planner/request record is missing"),
    "system_missing": ("unicycle.mcap", {"metadata": lambda n, v: (
        {k: x for k, x in v.items() if k != "system"} if n == runlog.PARAMETERS_RECORD else v)},
        "the vi_planner/parameters record lacks system;"),
    "steps_missing": ("bicycle.mcap", {"metadata": lambda n, v: (
        {k: x for k, x in v.items() if k != "steps"} if n == runlog.PARAMETERS_RECORD else v)},
        "the vi_planner/parameters record lacks steps;"),
    "odometry_received_ns_not_integer": (
        "unicycle_odometry.mcap", {"metadata": _set(runlog.REQUEST_RECORD, odometry_received_ns="1.5")},
        "odometry_received_ns in the vi_planner/request record: expected an integer number of nanoseconds, got '1.5'"),
    "empty_schema": ("unicycle.mcap", {"schema": lambda n, d: b"" if n == "nav_msgs/msg/Path" else d},
                     "channel /unicycle/vi_planner/path (nav_msgs/msg/Path): the schema is empty"),
    "point_as_float32": ("unicycle.mcap", {"schema": _in_section("geometry_msgs/Point", "float64", "float32")},
                         "channel /unicycle/vi_planner/request/start (geometry_msgs/msg/PoseStamped): the schema "
                         "differs from the installed definition: geometry_msgs/Point has 'float32 x', installed "
                         "'float64 x'"),
    "field_renamed": ("particle.mcap", {"schema": _in_section("diagnostic_msgs/KeyValue", "string value", "string val")},
                      "channel /particle/vi_planner/status (diagnostic_msgs/msg/DiagnosticStatus): the schema differs "
                      "from the installed definition: diagnostic_msgs/KeyValue has 'string val', installed 'string value'"),
    "unknown_type": ("particle.mcap", {"schema": lambda n, d: d.replace(b"uint32 nanosec", b"Nanosec nanosec")},
                     "the schema differs from the installed definition"),
    "type_hash_altered": ("bicycle.mcap", {"channel": lambda t, m: {**m, "topic_type_hash": "RIHS01_" + "0" * 64}
                                           if t.endswith("/controls") else m},
                          "channel /bicycle/vi_planner/controls (trajectory_msgs/msg/JointTrajectory): topic_type_hash "
                          "RIHS01_000"),
    "channel_missing": ("unicycle.mcap", {"channel": lambda t, m: None if t.endswith("/controls") else m},
                        "no trajectory_msgs/msg/JointTrajectory on a topic ending in '/controls'"),
    "status_twice": ("unicycle.mcap", {"message": _on_topic("/status", lambda d: [d, d])},
                     "2 messages on /unicycle/vi_planner/status, expected 1"),
    "path_missing_its_message": ("unicycle.mcap", {"message": _on_topic("/path", lambda d: [])},
                                 "no nav_msgs/msg/Path on a topic ending in '/path'"),
    "goal_twice": ("unicycle.mcap", {"message": _on_topic("/goal", lambda d: [d, d])},
                   "2 messages on /unicycle/vi_planner/request/goal, expected 1"),
    "bag_count_wrong": ("unicycle.mcap", {"metadata": lambda n, v: {
        **v, "serialized_metadata": v["serialized_metadata"].replace('"message_count": 1', '"message_count": 2', 1)}
        if n == runlog.ROSBAG2_RECORD else v},
        "the rosbag2 record's serialized_metadata says 2 message(s) on /unicycle/vi_planner/request/start; "
        "the file holds 1"),
    "status_text_not_utf8": ("unicycle.mcap", {"message": _on_topic("/status", _bad_utf8)},
                             "channel /unicycle/vi_planner/status (diagnostic_msgs/msg/DiagnosticStatus): message 0 "
                             "does not decode: UnicodeDecodeError"),
    "schema_not_utf8": ("unicycle.mcap", {"schema": lambda n, d: d + b"\xff" if n == "nav_msgs/msg/Path" else d},
                        "channel /unicycle/vi_planner/path (nav_msgs/msg/Path): the schema is not UTF-8 text"),
    "message_truncated": ("unicycle.mcap", {"message": _on_topic("/path", lambda d: [d[: len(d) // 2]])},
                          "channel /unicycle/vi_planner/path (nav_msgs/msg/Path): message 0 does not decode"),
    "file_truncated": ("unicycle.mcap", {"truncate": 0.6}, "is not a readable MCAP run log"),
    "rosbag2_record_not_yaml": ("unicycle.mcap", {"metadata": _set(runlog.ROSBAG2_RECORD, serialized_metadata="{:")},
                                "the rosbag2 record's serialized_metadata is not YAML"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupt_log_is_one_line_and_exit_2(case, tmp_path):
    src, hooks, words = CORRUPTIONS[case]
    bad = tmp_path / f"{case}.mcap"
    rewrite(DATA / src, bad, **hooks)
    proc = subprocess.run([sys.executable, "-m", "vi_planner.tools.replay", str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith(f"vi-planner replay: {bad}"), proc.stderr
    assert words in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_unchanged_rewrite_still_replays(tmp_path):
    # The corruptions above start from this copy: it alone must replay.
    for name in ("unicycle.mcap", "unicycle_odometry.mcap", "particle.mcap", "bicycle.mcap"):
        rewrite(DATA / name, tmp_path / name)
        assert replay.main([str(tmp_path / name)]) == 0


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1", "0", "1e-6x"])
def test_tolerance_must_be_a_positive_number(value):
    proc = subprocess.run([sys.executable, "-m", "vi_planner.tools.replay", str(DATA / "particle.mcap"),
                           "--tolerance", value], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "argument --tolerance: expected a" in proc.stderr
    assert proc.stdout == ""
    if value != "1e-6x":
        with pytest.raises(ValueError, match="tolerance"):
            replay.replay(DATA / "particle.mcap", float(value))


def test_a_different_configuration_is_reported(tmp_path, capsys):
    tampered = tmp_path / "unicycle_heavier.mcap"
    rewrite(DATA / "unicycle.mcap", tampered, **{"unicycle.J": 0.5})
    assert replay.main([str(tampered)]) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT: path positions differ by up to" in out
    assert "DIFFERENT: efforts differ by up to" in out


def test_a_different_horizon_is_reported(tmp_path, capsys):
    tampered = tmp_path / "particle_longer.mcap"
    rewrite(DATA / "particle.mcap", tampered, horizon=2.5)
    assert replay.main([str(tampered)]) == 1
    assert "DIFFERENT: path times differ by up to 0.5 s" in capsys.readouterr().out


def test_a_failure_that_now_succeeds_is_reported(tmp_path, capsys):
    tampered = tmp_path / "failed_but_not_now.mcap"
    rewrite(DATA / "failed_max_iterations.mcap", tampered, max_iterations=100)
    assert replay.main([str(tampered)]) == 1
    assert "DIFFERENT: status differs: logged 'max iterations', re-solved 'solved'" in capsys.readouterr().out


def test_unreadable_files_exit_2(tmp_path, capsys):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes((DATA / "particle.mcap").read_bytes()[:2000])
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="test")
        w.finish()
    assert replay.main([str(broken)]) == 2
    assert replay.main([str(other)]) == 2
    err = capsys.readouterr().err
    assert "broken.mcap is not a readable MCAP run log" in err
    assert "not a vi_planner run log" in err


def test_cli_dispatches_replay():
    proc = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "replay", str(DATA / "particle.mcap")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "agree within tolerance" in proc.stdout


def test_committed_failure_log_names_the_solvers_status():
    log = runlog.read_run_log(DATA / "failed_max_iterations.mcap")
    values = {kv.key: kv.value for kv in log.topic_ending("/status").message.values}
    assert (values["status"], values["solver_status"]) == ("max iterations", "Maximum_Iterations_Exceeded"), REGENERATE
    assert log.parameters["method"] == "auto"
    assert log.request["unwritten_logs"] == '{"count": 0, "last": []}'


# ------------------------------------------------------------------ what a machine or a warm start changes


def test_seconds_are_left_out_of_messages_and_nothing_else():
    a = ("max iterations: no convergence within 2 iterations; residuals reached: stationarity 0.0904, "
         "constraints 3.83e-06; the IPOPT fallback was not started (about 0.2 s needed, 0.17 s of the time "
         "limit of 0.2 s left)")
    assert replay.without_seconds(a) == replay.without_seconds(a.replace("0.17 s", "0.1 s").replace("0.2 s", "2e-1 s"))
    assert replay.without_seconds("took 12ms, then 1.5s") == "took …ms, then …s"
    for other in ("within 3 iterations", "stationarity 0.0905", "constraints 3.84e-06", "not started (about"):
        changed = a.replace(other.replace("3 it", "2 it").replace("0905", "0904").replace("84e", "83e")
                            .replace("not started (about", "started (about"), other)
        assert changed != a and replay.without_seconds(changed) != replay.without_seconds(a)
    assert replay.without_seconds("100 steps, 5 solves") == "100 steps, 5 solves"


def test_time_limited_failure_replays_without_its_seconds(capsys):
    log = runlog.read_run_log(DATA / "time_limited_failure.mcap")
    message = log.topic_ending("/status").message.message
    assert "the IPOPT fallback was not started" in message and " s left" in message, REGENERATE
    assert replay.main([str(DATA / "time_limited_failure.mcap")]) == 0
    out = capsys.readouterr().out
    assert "agree within tolerance" in out


def _status_text(old: bytes, new: bytes):
    assert len(old) == len(new)  # the CDR string keeps its length
    return {"message": _on_topic("/status", lambda d: [d.replace(old, new)])}


def test_time_limited_failure_with_another_message_is_reported(tmp_path, capsys):
    changed = tmp_path / "three_iterations.mcap"
    rewrite(DATA / "time_limited_failure.mcap", changed, **_status_text(b"within 2 iterations", b"within 3 iterations"))
    assert replay.main([str(changed)]) == 1
    assert "DIFFERENT: message differs (numbers of seconds left out)" in capsys.readouterr().out


def test_other_failures_compare_their_numbers(tmp_path, capsys):
    # An invalid request's message is not the solver's: every character counts.
    changed = tmp_path / "frame.mcap"
    rewrite(DATA / "refused_wrong_frame.mcap", changed, **_status_text(b"TF lookup", b"TF search"))
    assert replay.main([str(changed)]) == 1
    assert "DIFFERENT: message differs:" in capsys.readouterr().out


def test_warm_started_plan_agrees_within_the_warm_allowance(tmp_path, capsys):
    log = DATA / "unicycle_warm_3600.mcap"
    assert "warm" in runlog.read_run_log(log).request["solver_method"], REGENERATE
    assert replay.main([str(log)]) == 0
    out = capsys.readouterr().out
    assert "note: the node solved from a warm start" in out
    agree, lines = replay.replay(log)
    (path_line,) = [line for line in lines if "max |Δposition|" in line]
    dx = float(path_line.split("max |Δposition| ")[1].split(" m")[0])
    assert dx > replay.DEFAULT_TOLERANCE * 10  # the allowance is needed: cold and warm differ
    # The same log marked as a cold solve is held to the plain tolerance.
    cold = tmp_path / "marked_cold.mcap"
    rewrite(DATA / "unicycle_warm_3600.mcap", cold,
            metadata=_set(runlog.REQUEST_RECORD, solver_method="newton"))
    assert replay.main([str(cold)]) == 1
    assert "DIFFERENT: path positions differ by up to" in capsys.readouterr().out


def _path(points, duration):
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg

    msg = PathMsg()
    for i, (x, y) in enumerate(points):
        p = PoseStamped()
        ns = int(duration * 1e9 * i / (len(points) - 1))
        p.header.stamp.sec, p.header.stamp.nanosec = divmod(ns, 10**9)
        p.pose.position.x, p.pose.position.y = float(x), float(y)
        p.pose.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def test_tolerances_scale_with_the_plan():
    small = replay.tolerances(1e-6, _path([(0, 0), (0.5, 0.2)], 2.0), 1e-8, warm=False)
    assert (small.position, small.heading, small.time, small.effort) == (1e-6, 1e-6, 1e-6, 1e-6)
    # 30 m from the start: positions relative to that extent.
    far = replay.tolerances(1e-6, _path([(10, 0), (10, 30), (-10, 0)], 2.0), 1e-8, warm=False)
    assert far.position == pytest.approx(30e-6) and far.heading == 1e-6
    # A warm start adds WARM_ALLOWANCE x solver tolerance x duration (x extent for positions).
    warm = replay.tolerances(1e-6, _path([(0, 0), (2, 0)], 3600.0), 1e-8, warm=True)
    assert warm.heading == pytest.approx(1e-6 + replay.WARM_ALLOWANCE * 1e-8 * 3600)
    assert warm.position == pytest.approx(2 * warm.heading)
    assert warm.time == 1e-6  # the grid's times do not come from the solver


def _nan_at(topic_suffix, value):
    """A message hook: the float64 ``value`` in the message's CDR bytes becomes NaN."""
    import struct

    def hook(data):
        old = struct.pack("<d", value)
        assert data.count(old) == 1
        return [data.replace(old, struct.pack("<d", float("nan")))]
    return {"message": _on_topic(topic_suffix, hook)}


def test_nan_in_a_logged_plan_is_a_difference(tmp_path, capsys):
    log = runlog.read_run_log(DATA / "unicycle.mcap")
    x = log.topic_ending("/path").message.poses[40].pose.position.x
    u = log.topic_ending("/controls").message.points[40].effort[0]
    for name, hooks, words in (("path", _nan_at("/path", x), "path positions differ by up to nan m (pose 40"),
                               ("controls", _nan_at("/controls", u), "efforts differ by up to nan (point 40")):
        bad = tmp_path / f"nan_{name}.mcap"
        rewrite(DATA / "unicycle.mcap", bad, **hooks)
        assert replay.main([str(bad)]) == 1
        assert f"DIFFERENT: {words}" in capsys.readouterr().out


def _status_bytes(src: Path, ok: bool, message: str, **values) -> bytes:
    """The logged status of ``src`` with another level, message and key/values, as CDR."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    logged = runlog.read_run_log(src).topic_ending("/status").message
    status = DiagnosticStatus(level=DiagnosticStatus.OK if ok else DiagnosticStatus.ERROR, name=logged.name,
                              hardware_id=logged.hardware_id, message=message)
    status.values = [KeyValue(key=kv.key, value=values.get(kv.key, kv.value)) for kv in logged.values]
    return runlog.encode(status)


def test_a_time_limit_reached_on_one_side_only_says_why(tmp_path, capsys):
    # The log says the node ran out of time; this machine solves within the limit.
    data = _status_bytes(DATA / "unicycle.mcap", False, "time limit: time limit of 5 s reached", status="time limit")
    changed = tmp_path / "claimed_time_limit.mcap"
    rewrite(DATA / "unicycle.mcap", changed, message=_on_topic("/status", lambda d: [data]))
    assert replay.main([str(changed)]) == 1
    out = capsys.readouterr().out
    assert ("status differs: logged 'time limit', re-solved 'solved' (whether the time limit of 5 s is reached "
            "depends on the machine's speed and load)") in out


def test_rosbag2_record_written_as_yaml_is_read(tmp_path):
    # rosbag2 itself writes the record in YAML block style; its counts are checked too.
    import yaml

    def as_yaml(name, values, count=None):
        if name != runlog.ROSBAG2_RECORD:
            return values
        info = json.loads(values["serialized_metadata"])
        if count is not None:
            info["topics_with_message_count"][0]["message_count"] = count
        return {**values, "serialized_metadata": yaml.safe_dump(info, default_flow_style=False)}

    good, bad = tmp_path / "yaml.mcap", tmp_path / "yaml_bad_count.mcap"
    rewrite(DATA / "particle.mcap", good, metadata=as_yaml)
    assert not runlog.read_run_log(good).metadata[runlog.ROSBAG2_RECORD]["serialized_metadata"].startswith("{")
    assert replay.main([str(good)]) == 0
    rewrite(DATA / "particle.mcap", bad, metadata=lambda n, v: as_yaml(n, v, count=3))
    with pytest.raises(runlog.LogError, match=r"says 3 message\(s\) on /particle/vi_planner/request/start; "
                                                r"the file holds 1"):
        runlog.read_run_log(bad)
