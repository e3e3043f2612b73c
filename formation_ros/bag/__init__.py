"""Bag tools: recording, reading, replaying and scoring convoy runs.

Pure modules (no rclpy import): ``errors``, ``open``, ``salvage``, ``decode``, ``writer``,
``playback``, ``counts``, ``report``. ROS modules: ``record``, ``replay``.
"""
