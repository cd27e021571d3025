"""Session-wide settings: every rclpy process of the test run stays on loopback and in
a private ROS domain, and the venv is the ament prefix."""
import os
import sys

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

# The shared harness (test/harness.py): its fixtures (``ros``) are available to every module.
pytest_plugins = ["harness"]
