"""Shared by the runner and end-to-end tests: a DDS domain nobody else is using.

Several test sessions may run on one machine at once (CI, a developer's shell); two
convoys in one domain drive each other's robots. Each run gets a domain of its own, in
150..231 (test/conftest.py gives sessions 1..101, the runner's own default is 102..149),
and one where no participant answers within a short look is preferred.
"""
from __future__ import annotations

import os
import random
import subprocess
import sys

PROBE = """
import sys, time, rclpy
rclpy.init(domain_id=int(sys.argv[1]))
n = rclpy.create_node('_domain_probe', start_parameter_services=False, enable_rosout=False)
end = time.monotonic() + float(sys.argv[2])
seen = []
while time.monotonic() < end and not seen:
    rclpy.spin_once(n, timeout_sec=0.05)
    seen = [x for x in n.get_node_names() if x != '_domain_probe']
print(len(seen))
"""


def free_domain(look: float = 0.7, tries: int = 4) -> int:
    """A domain in 150..231 other than this session's, empty as far as a ``look``-second
    probe can tell (the last candidate is taken if all were busy)."""
    used = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    rng = random.SystemRandom()
    choice = used
    for _ in range(tries):
        choice = rng.choice([d for d in range(150, 232) if d != used])
        p = subprocess.run([sys.executable, "-c", PROBE, str(choice), str(look)],
                           capture_output=True, text=True, timeout=60,
                           env=dict(os.environ, ROS_DOMAIN_ID=str(choice)))
        if p.returncode == 0 and p.stdout.strip() == "0":
            return choice
    return choice
