"""Split into :mod:`.runtime` and :mod:`.params`; QoS from :mod:`formation_ros.contract`,
stamps from :mod:`formation_ros.convert` (this re-export goes with the redesign's last commit).
"""
from formation_ros.contract import (LATCHED_QOS, REFERENCE_QOS, RELIABLE_QOS,  # noqa: F401
                                    SENSOR_QOS)
from formation_ros.convert import sec_to_stamp, stamp_to_sec  # noqa: F401

from .params import (Check, Param, ParameterSet, any_number, any_value,  # noqa: F401
                     int_at_least, name_list, non_negative, one_of, param_table, param_values,
                     positive_number as positive)
from .runtime import (EXIT_ERROR, EXIT_OK, EXIT_REFUSED, HOOK_TIMEOUT,  # noqa: F401
                      SPIN_SLICE, TEARDOWN_TIMEOUT, StopRequest, TeardownGuard,
                      index_from_args, make_executor, now_sec, on_clock_advance,
                      repeat_while_held, run, run_nodes, shutdown_hooks)
