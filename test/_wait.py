"""Waiting on a condition with a deadline (no rclpy: the multi-host tests use it too)."""
from __future__ import annotations

import time
from typing import Callable


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.005) -> bool:
    """Poll ``pred`` until true or ``timeout`` s pass (a deadline, not a fixed sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()
