"""A node's logger without rclpy's caller search on every call.

rclpy's ``RcutilsLogger.log`` finds its caller with ``inspect.getframeinfo`` on every frame
up the stack (each reading the source file's lines and resolving its path): measured at
~1 ms of CPU per log line in a robot_host of 8 robots (cProfile, BENCHMARKS.md), where a
proximity guard that engages and releases logs several lines a second. :class:`FastLogger`
sends the same record (severity, logger name, message, caller's function, absolute file
path and line) to the same rcutils call, so console, log file and ``/rosout`` get what
they got before; a call with logging filters (``once``, ``throttle_duration_sec``, ...)
goes to rclpy's logger unchanged.
"""
from __future__ import annotations

import functools
import os
import sys

from rclpy.impl import rcutils_logger
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import LoggingSeverity

# a call with filters goes through rclpy, which must see its caller, not this module
rcutils_logger._internal_callers.append(os.path.realpath(__file__))


@functools.lru_cache(maxsize=256)
def _abspath(filename: str) -> str:
    return os.path.abspath(filename)


class FastLogger:
    """``logger`` (an rclpy ``RcutilsLogger``) with cheap ``debug`` ... ``fatal``; every
    other attribute is ``logger``'s."""

    def __init__(self, logger):
        self._logger = self.base = logger
        self.name = logger.name

    @staticmethod
    def applies(logger) -> bool:
        """``logger`` is rclpy's own (not a wrapper that must see every call)."""
        return type(logger) is rcutils_logger.RcutilsLogger

    def __getattr__(self, attr):
        return getattr(self._logger, attr)

    def _log(self, message, severity: LoggingSeverity, kwargs: dict) -> bool:
        if kwargs:          # filters keep rclpy's own bookkeeping per caller
            return self._logger.log(message, severity, **kwargs)
        name = self.name
        if not _rclpy.rclpy_logging_logger_is_enabled_for(name, severity):
            return False
        frame = sys._getframe(2)       # the caller of debug() ... fatal()
        code = frame.f_code
        _rclpy.rclpy_logging_rcutils_log(severity, name, message, code.co_name,
                                         _abspath(code.co_filename), frame.f_lineno)
        return True

    def debug(self, message, **kwargs) -> bool:
        return self._log(message, LoggingSeverity.DEBUG, kwargs)

    def info(self, message, **kwargs) -> bool:
        return self._log(message, LoggingSeverity.INFO, kwargs)

    def warning(self, message, **kwargs) -> bool:
        return self._log(message, LoggingSeverity.WARN, kwargs)

    warn = warning

    def error(self, message, **kwargs) -> bool:
        return self._log(message, LoggingSeverity.ERROR, kwargs)

    def fatal(self, message, **kwargs) -> bool:
        return self._log(message, LoggingSeverity.FATAL, kwargs)
