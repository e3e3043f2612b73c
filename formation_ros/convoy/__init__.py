"""The ``convoy`` runner (a whole simulated convoy over DDS), its plan shared with the
launch file, and the command-line tools around it (``estop``)."""
