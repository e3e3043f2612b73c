"""Offline convoy runs without DDS: the one event loop, single runs, numpy batches, ``formation_sim``.

Built on :mod:`formation_ros.core` (the agents and robot model the nodes run) and scored by
:mod:`formation_ros.analysis`, so an offline result predicts a result over DDS.
"""
