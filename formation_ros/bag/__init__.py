"""Bag tools: recording, reading, replaying and scoring convoy runs (issue 4).

Pure modules (no rclpy import): ``errors``, ``topics``, ``io``, ``writer``.
ROS modules: ``record``, ``replay``.
"""
