"""launch/planner.launch.py, read with Python's ast.

launch and launch_ros are not on PyPI (no ros-jazzy-launch-ros wheel), so the file
cannot be run in the venv.  The checks here read its syntax tree instead: the launch
arguments it declares, the substitutions it uses, and the Node action it builds, which
must name the console script that setup.py installs.
"""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "planner.launch.py"


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and (getattr(n.func, "id", None) == name or getattr(n.func, "attr", None) == name)]


def _const(node):
    assert isinstance(node, ast.Constant), ast.dump(node)
    return node.value


def _launch_configuration_name(node):
    """'x' for ``LaunchConfiguration('x')``, else None."""
    if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "LaunchConfiguration":
        return _const(node.args[0])
    return None


def _declared(tree):
    out = {}
    for call in _calls(tree, "DeclareLaunchArgument"):
        kw = {k.arg: k.value for k in call.keywords}
        out[_const(call.args[0])] = kw.get("default_value")
    return out


def test_launch_file_declares_namespace_with_empty_default():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    declared = _declared(tree)
    assert "namespace" in declared, f"declared launch arguments: {sorted(declared)}"
    assert _const(declared["namespace"]) == "", "namespace must default to none (node /vi_planner)"
    assert "params_file" in declared


def test_node_runs_in_the_namespace_with_the_params_file():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    (node,) = _calls(tree, "Node")
    kw = {k.arg: k.value for k in node.keywords}
    assert _launch_configuration_name(kw.get("namespace")) == "namespace", \
        "Node(...) must get namespace=LaunchConfiguration('namespace')"
    assert _const(kw["name"]) == "vi_planner"
    assert _const(kw["package"]) == "vi_planner"
    params = kw["parameters"]
    assert isinstance(params, ast.List)
    assert [_launch_configuration_name(p) for p in params.elts] == ["params_file"]
    # The executable is the console script setup.py installs.
    scripts = re.findall(r'"(\S+) = vi_planner\.ros\.node:main"', (ROOT / "setup.py").read_text())
    assert scripts == [_const(kw["executable"])]


def test_every_launch_configuration_is_declared():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    used = {_launch_configuration_name(c) for c in _calls(tree, "LaunchConfiguration")}
    assert used and used <= set(_declared(tree)), f"used {sorted(used)}, declared {sorted(_declared(tree))}"


def test_default_params_file_is_installed():
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    (join,) = [c for c in _calls(tree, "join") if any(isinstance(a, ast.Constant) and a.value == "planner.yaml"
                                                      for a in c.args)]
    parts = [_const(a) for a in join.args[1:]]
    assert parts == ["config", "planner.yaml"]
    assert (ROOT / "config" / "planner.yaml").is_file()
    assert '("share/" + package_name + "/config", glob("config/*.yaml"))' in (ROOT / "setup.py").read_text()
