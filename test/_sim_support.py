"""Shared by the runner and end-to-end tests: a DDS domain nobody else is using.

Several test sessions may run on one machine at once (CI, a developer's shell); two
convoys in one domain drive each other's robots. Each run gets a domain of its own from
formation_ros.convoy.domains: 1..100 (above 100 Fast DDS's ports fall in Linux's ephemeral
range, where discovery fails at random), reserved by a lock the kernel drops when this
session exits, and one where no participant answers within a short look.
"""
from __future__ import annotations

import os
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


#: Domains this session holds. They are kept until it exits: a SIGKILLed child's
#: participants linger in their domain until their lease expires, so no later test of this
#: session takes a domain an earlier one used.
_HELD: list = []


def _busy(domain: int, look: float) -> bool:
    p = subprocess.run([sys.executable, '-c', PROBE, str(domain), str(look)],
                       capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
    return not (p.returncode == 0 and p.stdout.strip() == '0')


def free_domain(look: float = 0.7, tries: int = 6) -> int:
    """A reserved domain in 1..100 other than this session's, empty as far as a
    ``look``-second probe can tell; :class:`~formation_ros.convoy.domains.NoFreeDomain`
    when ``tries`` of them were all busy."""
    from formation_ros.convoy.domains import reserve_unused

    used = int(os.environ.get('ROS_DOMAIN_ID', '0'))
    r = reserve_unused(lambda d: _busy(d, look), exclude={r.domain for r in _HELD} | {used},
                       tries=tries, held=_HELD)
    return r.domain
