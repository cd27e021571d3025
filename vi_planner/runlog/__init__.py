"""Run logs: one MCAP file per request, written and read without rclpy (:mod:`.mcap_log`)."""
