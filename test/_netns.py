"""Simulated "hosts" for multi-host tests (issue 16): Linux network namespaces on a bridge.

Each host is a namespace with its loopback up, one veth (``eth0``) with an address in
10.231.0.0/24 and, unless asked otherwise, a multicast route (DDS discovery). The other
end of every veth sits on a bridge in the root namespace; taking that end down cuts the
host off like a WiFi dropout, while its own interface, address and routes stay as they
were. Names carry this process's pid, so parallel test sessions never collide, and
:func:`cleanup_stale` removes what a killed session (pid gone) left behind.
Namespaces share the CPU, the clock and the file system (/dev/shm too: see
:data:`UDP_ONLY`).
"""
from __future__ import annotations

import ctypes
import os
import re
import signal
import subprocess

import pytest

#: every namespace, bridge and veth name starts with this, then the owner's pid
PREFIX = 'fmh'
SUBNET = '10.231.0'
#: Fast DDS's shared-memory transport would join processes in different namespaces
#: through the shared /dev/shm; hosts talk UDP only, as separate computers do
UDP_ONLY = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
_NAME = re.compile(rf'^{PREFIX}(\d+)x')
_counter = 0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check,
                          timeout=30)


def netns_unavailable() -> str | None:
    """Why this machine cannot create network namespaces, or None."""
    if os.geteuid() != 0:
        return "multi-host tests need root for 'ip netns' (network namespaces)"
    probe = f'{PREFIX}{os.getpid()}xprobe'
    try:
        p = _ip('netns', 'add', probe, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"'ip netns' is not available: {e}"
    if p.returncode != 0:
        return f"'ip netns add' is not permitted here: {p.stderr.strip()}"
    _ip('netns', 'del', probe, check=False)
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_LIBC = ctypes.CDLL('libc.so.6', use_errno=True)


def die_with_parent() -> None:
    """``preexec_fn``: SIGTERM this child when the test process dies, even by SIGKILL
    (``ip netns exec`` execs the program, which keeps it)."""
    _LIBC.prctl(1, signal.SIGTERM, 0, 0, 0)       # PR_SET_PDEATHSIG


def cleanup_stale() -> None:
    """Delete namespaces and links of ours whose owner process is gone, and kill what
    still runs in them."""
    ns = _ip('netns', 'list', check=False).stdout.split('\n')
    for line in ns:
        name = line.split(' ')[0]
        m = _NAME.match(name)
        if m and not _alive(int(m.group(1))):
            for pid in _ip('netns', 'pids', name, check=False).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip('netns', 'del', name, check=False)
    for line in _ip('-o', 'link', 'show', check=False).stdout.splitlines():
        parts = line.split(':')
        if len(parts) > 1:
            name = parts[1].strip().split('@')[0]
            m = _NAME.match(name)
            if m and not _alive(int(m.group(1))):
                _ip('link', 'del', name, check=False)


class Hosts:
    """Namespaces ``names`` on one bridge; ``hosts.ns[name]``, ``hosts.addr[name]``."""

    def __init__(self, names: list[str], multicast: bool = True):
        global _counter
        _counter += 1
        self.tag = f'{PREFIX}{os.getpid()}x{_counter}'
        self.bridge = f'{self.tag}br'
        self.ns: dict[str, str] = {}
        self.addr: dict[str, str] = {}
        self.port: dict[str, str] = {}      # the bridge-side veth end of each host
        try:
            _ip('link', 'add', self.bridge, 'type', 'bridge')
            _ip('link', 'set', self.bridge, 'up')
            for k, h in enumerate(names, start=1):
                self._add(h, k, multicast)
        except BaseException:
            self.close()
            raise

    def _add(self, h: str, k: int, multicast: bool) -> None:
        ns, port = f'{self.tag}{h}', f'{self.tag}{h}p'
        assert len(port) <= 15, port                 # IFNAMSIZ
        _ip('netns', 'add', ns)
        self.ns[h] = ns
        _ip('link', 'add', port, 'type', 'veth', 'peer', 'name', 'eth0', 'netns', ns)
        self.port[h] = port
        _ip('link', 'set', port, 'master', self.bridge)
        _ip('link', 'set', port, 'up')
        self.addr[h] = f'{SUBNET}.{k}'     # each bridge its own network: no clash
        _ip('-n', ns, 'addr', 'add', f'{self.addr[h]}/24', 'dev', 'eth0')
        _ip('-n', ns, 'link', 'set', 'lo', 'up')
        _ip('-n', ns, 'link', 'set', 'eth0', 'up')
        if multicast:
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')

    def prefix(self, h: str) -> list[str]:
        """The command that runs a program on host ``h``."""
        return ['ip', 'netns', 'exec', self.ns[h]]

    def link(self, h: str, up: bool) -> None:
        """Cut host ``h`` off the bridge (or plug it back in)."""
        _ip('link', 'set', self.port[h], 'up' if up else 'down')

    def block_multicast(self) -> None:
        """The bridge stops forwarding multicast (as many WiFi access points do): no
        multicast flooding on any port, and no snooping that could learn groups."""
        subprocess.run(['ip', 'link', 'set', self.bridge, 'type', 'bridge',
                        'mcast_snooping', '0'], check=True, capture_output=True)
        for port in self.port.values():
            subprocess.run(['bridge', 'link', 'set', 'dev', port, 'mcast_flood', 'off'],
                           check=True, capture_output=True)

    def close(self) -> None:
        for ns in self.ns.values():
            _ip('netns', 'del', ns, check=False)   # its veth end goes with it
        for port in self.port.values():
            _ip('link', 'del', port, check=False)
        _ip('link', 'del', self.bridge, check=False)
        self.ns.clear()
        self.port.clear()


@pytest.fixture
def hosts():
    """``hosts(["a", "b"], multicast=True)`` -> :class:`Hosts`, torn down after the test."""
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    cleanup_stale()
    made: list[Hosts] = []

    def make(names, multicast=True):
        made.append(Hosts(list(names), multicast))
        return made[-1]

    yield make
    for h in made:
        h.close()
