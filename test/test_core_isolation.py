"""vi_planner.core must work where rclpy cannot be imported."""
import json
import subprocess
import sys

BLOCK_RCLPY = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == "rclpy" or name.startswith("rclpy.") or name.endswith("_msgs"):
            raise ImportError(f"{name} is blocked in this test")
        return None
sys.meta_path.insert(0, _Block())
"""


def test_core_imports_and_plans_without_rclpy():
    code = BLOCK_RCLPY + """
try:
    import rclpy
    raise SystemExit("rclpy import was not blocked")
except ImportError:
    pass
import vi_planner.core as core
res = core.Planner(core.get_system("particle"), 20).solve(
    core.BoundaryState([0, 0, 0]), core.BoundaryState([1, 0.5, 0.8]), 2.0)
import json
print(json.dumps({"success": res.success, "rclpy": "rclpy" in sys.modules}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert data == {"success": True, "rclpy": False}
