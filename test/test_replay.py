"""``vi-planner replay`` on the run logs committed under test/data/.

The logs were written by vi_planner_node itself (scripts/make_test_logs.py).  If a core
change alters the numerics on purpose, these tests fail until the logs are regenerated:
    .venv/bin/python scripts/make_test_logs.py
"""
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from vi_planner.runlog import mcap_log
from vi_planner.tools import replay

DATA = Path(__file__).resolve().parent / "data"
LOGS = sorted(DATA.glob("*.mcap"))
REGENERATE = "logs out of date? regenerate with: .venv/bin/python scripts/make_test_logs.py"


def test_committed_logs_cover_each_system_and_a_failure():
    assert {p.name for p in LOGS} >= {"particle.mcap", "unicycle.mcap", "bicycle.mcap",
                                      "unicycle_odometry.mcap", "failed_max_iterations.mcap",
                                      "refused_wrong_frame.mcap"}
    systems = {mcap_log.read_run_log(p).parameters["system"] for p in LOGS}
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
    log = mcap_log.read_run_log(DATA / "unicycle_odometry.mcap")
    (odom,) = log.by_type("nav_msgs/msg/Odometry")
    assert odom.topic == "/unicycle_odometry/odom"
    assert odom.message.twist.twist.linear.x == 0.4
    assert log.topic_ending("/request/start").message.header.frame_id == ""


def rewrite(src: Path, dst: Path, **params):
    """Copy a run log record by record, changing some logged parameters."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = McapWriter(g)
        w.start(profile="ros2", library="test")
        schemas = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], dict(c.metadata))
                    for cid, c in summary.channels.items()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        for record in reader.iter_metadata():
            values = dict(record.metadata)
            if record.name == mcap_log.PARAMETERS_RECORD:
                values.update(mcap_log.encode_parameters(params))
            w.add_metadata(record.name, values)
        w.finish()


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
    log = mcap_log.read_run_log(DATA / "failed_max_iterations.mcap")
    values = {kv.key: kv.value for kv in log.topic_ending("/status").message.values}
    assert (values["status"], values["solver_status"]) == ("max iterations", "Maximum_Iterations_Exceeded"), REGENERATE
    assert log.parameters["method"] == "auto"
    assert log.request["unwritten_logs"] == '{"count": 0, "last": []}'
