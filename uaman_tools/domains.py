"""ROS domains of this host for uaman's runs: the environment, the participants on one, the per-node locks."""

from __future__ import annotations

import fcntl
import math
import os
import random
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ['check_domain', 'domain_participants', 'lock_domain', 'node_env', 'pick_domain', 'take_domain']


def node_env(domain: int, discovery: str = 'LOCALHOST') -> dict[str, str]:
    """Return this process's environment with the run's ROS domain and discovery range."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
    prefix = sys.prefix
    if prefix not in env.get('AMENT_PREFIX_PATH', '').split(':'):
        env['AMENT_PREFIX_PATH'] = ':'.join(p for p in (prefix, env.get('AMENT_PREFIX_PATH')) if p)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def domain_participants(domain: int) -> int:
    """Count the DDS participants of this host on a ROS domain.

    They are the metatraffic unicast ports bound of the domain's RTPS port range (7400 + 250 domain
    + 10 + 2 i, RTPS 2.x 9.6.1.1). Costs < 1 ms; does not see participants of other hosts.
    """
    base = 7400 + 250 * domain
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            ports.add(int(line.split()[1].rsplit(':', 1)[1], 16))
    return sum(1 for p in ports if base + 10 <= p < base + 250 and (p - base - 10) % 2 == 0)


def _lock_path(domain: int, name: str) -> Path:
    return Path(tempfile.gettempdir()) / f'uaman-domain-{domain}-{name}.lock'


def lock_domain(domain: int, names: Sequence[str]) -> list[int] | None:
    """Take this host's locks of the nodes ``names`` on a ROS domain for one run: their descriptors.

    None (nothing held) when another run here holds one of them. An flock on
    ``<tmp>/uaman-domain-N-NAME.lock`` per node, held until the descriptor is closed (the run's
    end, or the runner's death: the kernel lets it go): two runs started at the same instant
    cannot both start a plant on one domain and wait for each other's nodes, while runs of
    other nodes of one run (``--only``, hosts sharing this machine) take different locks.
    """
    fds: list[int] = []
    for name in names:
        fd = os.open(_lock_path(domain, name), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            for held in fds:
                os.close(held)
            return None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        fds.append(fd)
    return fds


def _holders(domain: int, names: Sequence[str]) -> str:
    out = []
    for name in names:
        try:
            fd = os.open(_lock_path(domain, name), os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except BlockingIOError:
            out.append(f"{name} (pid {_lock_path(domain, name).read_text().strip() or '?'})")
        finally:
            os.close(fd)
    return ', '.join(out)


def take_domain(domain: int | None, names: Sequence[str]) -> tuple[int, list[int]]:
    """Return (domain, the locks' descriptors) for a run of ``names``: ``domain``, or a free one.

    ValueError when another uaman run on this host runs one of ``names`` on ``domain``.
    """
    if domain is None:
        for d in random.sample(range(1, 101), 100):
            if not domain_participants(d):
                fds = lock_domain(d, names)
                if fds is not None:
                    return d, fds
        raise RuntimeError('no free ROS domain in 1..100: every one has DDS participants on this host '
                           'or another run; give --domain')
    fds = lock_domain(domain, names)
    if fds is None:
        raise ValueError(f'ROS_DOMAIN_ID={domain} is in use by another uaman run on this host: its '
                         f'{_holders(domain, names)}; two runs on one domain wreck each other; choose '
                         'another --domain, or leave it out to get a free one')
    return domain, fds


def pick_domain(candidates: list[int] | None = None) -> int:
    """Pick a domain without any participant on this host, from ``candidates`` (default 1..100 shuffled)."""
    if candidates is None:
        candidates = random.sample(range(1, 101), 100)
    for d in candidates:
        if not domain_participants(d):
            return d
    raise RuntimeError(f'no free ROS domain among {len(candidates)}: every one has DDS participants '
                       'on this host; give --domain')


def check_domain(domain: int, names: tuple[str, ...], *, discovery: str = 'LOCALHOST',
                 wait: float = 8.0) -> list[str]:
    """Refuse (ValueError) a domain on which nodes of these names already run (another run).

    Returns the other nodes seen there (observers). Without participants on the domain it costs
    < 1 ms; with some it waits for the graph (rclpy) until it lists their nodes, at most ``wait`` s.
    """
    if not domain_participants(domain):
        return []
    from uaman_ros.ros_common import graph_probe

    seen: set[str] = set()
    with graph_probe(domain, discovery=discovery, name='uaman_domain_check') as node:
        end = time.monotonic() + wait
        settled = math.inf
        while time.monotonic() < min(end, settled):
            now = {n for n, _ in node.get_node_names_and_namespaces() if n != node.get_name()}
            if now - seen:
                settled = time.monotonic() + 0.5  # more may follow the first: name them all
            seen |= now
            time.sleep(0.05)
    clash = sorted(seen & set(names))
    if clash:
        raise ValueError(f'ROS_DOMAIN_ID={domain} is in use: nodes {", ".join(clash)} already run there '
                         f'(another run?) and two runs on one domain wreck each other; choose another '
                         f'--domain, or leave it out to get a free one')
    return sorted(seen)
