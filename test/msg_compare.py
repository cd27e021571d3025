"""Shared test helper: compare a decoded (mcap_ros2 / rosbags) message with the rclpy one."""


def assert_same(decoded, original, where="msg"):
    """Field-by-field equality of a decoded message and the rclpy original."""
    if hasattr(original, "get_fields_and_field_types"):
        for name in original.get_fields_and_field_types():
            assert_same(getattr(decoded, name), getattr(original, name), f"{where}.{name}")
    elif isinstance(original, (bytes, bytearray)):
        assert int(decoded) == original[0], where
    elif isinstance(original, (list, tuple)) or type(original).__name__ in ("array", "ndarray"):
        assert len(decoded) == len(original), where
        for i, (d, o) in enumerate(zip(decoded, original)):
            assert_same(d, o, f"{where}[{i}]")
    else:
        assert decoded == original, where
