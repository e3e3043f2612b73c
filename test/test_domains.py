"""Domain reservations (formation_ros.convoy.domains): safe range, exclusive, released on
close and when the holder dies, however it dies. Real lock files in tmp_path."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys

import pytest

from formation_ros.convoy import domains

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def locks(tmp_path, monkeypatch):
    monkeypatch.setenv('FORMATION_DOMAIN_LOCKS', str(tmp_path / 'locks'))
    return tmp_path / 'locks'


def test_safe_domains_keep_every_port_below_linux_ephemeral_range():
    for d in domains.SAFE:
        assert domains.ports(d)[1] < 32768, d
    assert 0 not in domains.SAFE and 100 in domains.SAFE and 101 not in domains.SAFE


def test_unsafe_reason_names_the_domain_and_the_ranges(monkeypatch):
    monkeypatch.setattr(domains, 'ephemeral_range', lambda: (32768, 60999))
    assert domains.unsafe_reason(50) is None
    why = domains.unsafe_reason(196)
    assert 'ROS_DOMAIN_ID=196' in why and '56400' in why and '32768-60999' in why
    assert '1..100' in why
    assert domains.unsafe_reason(101) is not None     # room for 54 participants only
    assert 'outside' in domains.unsafe_reason(233)
    # a machine whose ephemeral range starts higher: 150 is fine there
    monkeypatch.setattr(domains, 'ephemeral_range', lambda: (61000, 65535))
    assert domains.unsafe_reason(150) is None


def test_a_reserved_domain_is_not_given_twice_until_released(locks):
    first = domains.reserve(rng=random.Random(1))
    assert first.domain in domains.SAFE
    assert domains.try_reserve(first.domain) is None
    others = [domains.reserve() for _ in range(5)]
    assert len({first.domain, *(r.domain for r in others)}) == 6
    first.release()
    again = domains.try_reserve(first.domain)
    assert again is not None
    for r in [again, *others]:
        r.release()


def test_exclude_and_exhaustion(locks):
    held = sorted((domains.reserve(candidates=range(10, 13)) for _ in range(3)),
                  key=lambda r: r.domain)
    assert [r.domain for r in held] == [10, 11, 12]
    with pytest.raises(RuntimeError, match='reserved by another process'):
        domains.reserve(candidates=range(10, 13))
    held[1].release()
    with pytest.raises(RuntimeError):
        domains.reserve(candidates=range(10, 13), exclude=[11])
    with domains.reserve(candidates=range(10, 13)) as r:
        assert r.domain == 11
    for r in held:
        r.release()


HOLDER = """
import sys, time
from formation_ros.convoy.domains import try_reserve
r = try_reserve(int(sys.argv[1]))
print("held" if r else "busy", flush=True)
time.sleep(60)
"""


def test_a_sigkilled_holder_leaves_no_stale_reservation(locks):
    env = dict(os.environ, PYTHONPATH=ROOT, FORMATION_DOMAIN_LOCKS=str(locks))
    p = subprocess.Popen([sys.executable, '-c', HOLDER, '42'], env=env, stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == 'held'
        assert domains.try_reserve(42) is None      # held by the other process
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    r = domains.try_reserve(42)
    assert r is not None
    r.release()


def test_the_session_domain_is_reserved_and_safe():
    d = int(os.environ['ROS_DOMAIN_ID'])
    if 'FORMATION_TEST_DOMAIN' in os.environ:
        pytest.skip('domain pinned by FORMATION_TEST_DOMAIN')
    assert d in domains.SAFE
    assert domains.try_reserve(d) is None           # conftest holds it


def test_no_free_domain_fails_loudly_and_keeps_the_busy_ones(locks):
    """Every probed domain busy: an error naming them, never a busy domain handed out."""
    held = []
    looked = []

    def busy(d):
        looked.append(d)
        return True

    with pytest.raises(domains.NoFreeDomain, match='participants') as e:
        domains.reserve_unused(busy, tries=4, held=held, candidates=range(20, 30))
    assert len(looked) == 4 and len(set(looked)) == 4
    assert all(str(d) in str(e.value) for d in looked)
    assert sorted(r.domain for r in held) == sorted(looked)     # still reserved by us
    assert all(domains.try_reserve(d) is None for d in looked)
    # the one empty domain among busy ones is taken; then all are reserved: loud too
    r = domains.reserve_unused(lambda d: d != 42, held=held, tries=3, candidates=range(40, 43))
    assert r.domain == 42
    with pytest.raises(domains.NoFreeDomain, match='reserved by another process'):
        domains.reserve_unused(lambda d: False, candidates=[42])
    for r in held:
        r.release()
