"""One robot of the convoy: the node (:mod:`.node`), its lock step and telemetry, its inputs."""
