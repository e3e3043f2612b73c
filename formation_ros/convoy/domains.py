"""Choosing a ROS_DOMAIN_ID that is safe on Linux and not in use by another convoy.

Fast DDS computes its UDP ports from the domain: ``7400 + 250 * domain`` plus a few per
participant. Above domain 101 those ports fall in Linux's ephemeral range (32768-60999,
``/proc/sys/net/ipv4/ip_local_port_range``), where the kernel hands the same numbers to
any process's outgoing sockets, Fast DDS's own senders included. ROS 2's documentation
("About Domain ID") therefore says: choose a domain between 0 and 101. :data:`SAFE` is
1..100 (0 is everyone's default; 101 leaves room for only 54 participants below 32768, and
a 30-robot convoy has 62).

:func:`reserve` picks one of them that no other process on this machine has reserved
through this module: it holds an exclusive ``flock`` on a file per domain, which the
kernel releases when the holder exits, however it exits (no stale reservations after a
SIGKILL). It cannot see a ROS user who set ``ROS_DOMAIN_ID`` by hand; the convoy runner
also warns when it finds someone else's publishers on its topics.
"""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path
from typing import Callable, Iterable

#: Domains whose ports stay below Linux's ephemeral range for 120 participants or more.
SAFE = range(1, 101)


def ephemeral_range() -> tuple[int, int]:
    """This machine's ephemeral port range (Linux's default when it cannot be read)."""
    try:
        lo, hi = Path('/proc/sys/net/ipv4/ip_local_port_range').read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999


def ports(domain: int, participants: int = 120) -> tuple[int, int]:
    """The lowest and highest UDP port Fast DDS uses in ``domain`` for up to
    ``participants`` participants (RTPS 9.6.1.1 with Fast DDS's default gains)."""
    base = 7400 + 250 * domain
    return base, base + 11 + 2 * (participants - 1)


def unsafe_reason(domain: int) -> str | None:
    """Why ``domain`` is a bad choice on this machine, or None."""
    if not 0 <= domain <= 232:
        return f'ROS_DOMAIN_ID={domain} is outside 0..232'
    lo, hi = ports(domain)
    elo, ehi = ephemeral_range()
    if lo <= ehi and hi >= elo:
        return (f"ROS_DOMAIN_ID={domain} puts DDS ports {lo}-{hi} in this machine's ephemeral "
                f'port range {elo}-{ehi}, where other sockets can take them and discovery '
                f'fails at random; choose 1..{SAFE[-1]}')
    return None


class Reservation:
    """A domain held for this process until :meth:`release` (or exit)."""

    def __init__(self, domain: int, fd: int):
        self.domain = domain
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)   # closing drops the flock
            self._fd = None

    def __enter__(self) -> 'Reservation':
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'Reservation(domain={self.domain}, held={self._fd is not None})'


def lock_dir() -> Path:
    d = Path(os.environ.get('FORMATION_DOMAIN_LOCKS', '')
             or Path(tempfile.gettempdir()) / 'formation_ros-domains')
    d.mkdir(parents=True, exist_ok=True)
    return d


def try_reserve(domain: int) -> Reservation | None:
    """Reserve ``domain`` if no other process holds it."""
    fd = os.open(lock_dir() / f'{domain}.lock', os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return Reservation(domain, fd)


def reserve(exclude: Iterable[int] = (), candidates: Iterable[int] = SAFE,
            rng: random.Random | None = None) -> Reservation:
    """A reserved domain from ``candidates`` (in random order), none of ``exclude``.
    Raises RuntimeError when every candidate is held."""
    skip = set(exclude)
    pool = [d for d in candidates if d not in skip]
    (rng or random.SystemRandom()).shuffle(pool)
    for d in pool:
        r = try_reserve(d)
        if r is not None:
            return r
    raise RuntimeError(f'every ROS domain in {candidates} is reserved by another process '
                       f'(locks in {lock_dir()}); set ROS_DOMAIN_ID yourself')


class NoFreeDomain(RuntimeError):
    """Every domain looked at was reserved or had participants in it."""


def reserve_unused(in_use: Callable[[int], bool], exclude: Iterable[int] = (), tries: int = 6,
                   held: list | None = None, candidates: Iterable[int] = SAFE) -> Reservation:
    """A reserved domain where ``in_use(domain)`` (e.g. a short DDS probe) saw nobody.

    Up to ``tries`` reservations are probed; a busy one stays reserved (appended to ``held``
    with the free one, so the caller keeps them all and never probes them again). When all
    ``tries`` are busy this raises :class:`NoFreeDomain` rather than hand out a domain where
    another convoy's processes would drive ours."""
    skip = set(exclude)
    busy = []
    for _ in range(tries):
        try:
            r = reserve(exclude=skip, candidates=candidates)
        except RuntimeError as e:
            raise NoFreeDomain(f'{e}; busy: {busy}') from None
        skip.add(r.domain)
        if held is not None:
            held.append(r)
        if not in_use(r.domain):
            return r
        busy.append(r.domain)
    raise NoFreeDomain(f'no free ROS domain: the {tries} domains reserved ({busy}) all have '
                       'participants in them; stop the other ROS processes or set '
                       'ROS_DOMAIN_ID to a domain you know is empty')
