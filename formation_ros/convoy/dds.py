"""The Fast DDS profile a many-process convoy on one machine needs (``config/fastdds_localhost.xml``).

With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps discovers through unicast
initial peers on 127.0.0.1, and only the first 32 participants of a domain on the host are
reached that way: participants beyond them never discover each other (the profile's
comment has the measurement). :func:`localhost_profile_env` points Fast DDS at the
package's profile, which widens that range, for the processes the convoy runner and the
launch file start when there are more than 32 of them (smaller convoys keep Fast DDS's
stock settings) and for bench_scale's, unless the user already chose a profile.
"""
from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

from ..paths import config_file

PROFILE = 'fastdds_localhost.xml'
#: Environment variables through which Fast DDS (2.x; 3.x) loads an XML profile file.
PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: Fast DDS also loads this file from the working directory by itself.
CWD_PROFILE = 'DEFAULT_FASTRTPS_PROFILES.xml'
#: Participants of one domain that discover each other on LOCALHOST without the profile.
LOCALHOST_PEERS = 32


def localhost_profile_env(env: MutableMapping[str, str], cwd: str | Path | None = None,
                          participants: int | None = None) -> str | None:
    """Set ``FASTRTPS_DEFAULT_PROFILES_FILE`` in ``env`` to the package's profile when it
    applies: discovery is LOCALHOST, the RMW is Fast DDS (the Jazzy default), no profile
    is chosen yet (neither variable set, no ``DEFAULT_FASTRTPS_PROFILES.xml`` in ``cwd``)
    and, if ``participants`` (the processes that will meet in the domain) is given, there
    are more of them than :data:`LOCALHOST_PEERS`: below that Fast DDS's stock settings
    already reach everyone, and a convoy keeps them. Returns the profile's path if set,
    else None (``env`` unchanged)."""
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').upper() != 'LOCALHOST':
        return None
    if participants is not None and participants <= LOCALHOST_PEERS:
        return None
    rmw = env.get('RMW_IMPLEMENTATION', '')
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return None
    if any(env.get(v) for v in PROFILE_VARS):
        return None
    if (Path(cwd if cwd is not None else os.getcwd()) / CWD_PROFILE).is_file():
        return None
    path = str(config_file(PROFILE))
    env[PROFILE_VARS[0]] = path
    return path
