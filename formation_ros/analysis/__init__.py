"""Scoring convoy runs: the paper's metrics, series built from topics, recorded robots.

Offline runs, live runs and bags all become :class:`~formation_ros.analysis.metrics.RobotSeries`
and are scored by the same code. Imports :mod:`formation_ros.core`, never a node or rclpy.
"""
