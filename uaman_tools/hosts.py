"""Emulated hosts on one machine, for tests and benchmarks that cross a network.

Each host is a Linux network namespace with one interface ``eth0`` (a veth
link) on a bridge that lives in a namespace of its own, so nothing is added
to the machine's own network. Addresses are 10.213.0.1, .2, ... /24 inside
those namespaces only. Needs root and iproute2 (``ip netns``, ``ip link``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Sequence

__all__ = ['Hosts', 'hosts_unavailable']

SUBNET = '10.213.0.'


def _ip(*args: str) -> None:
    res = subprocess.run(['ip', *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")


def hosts_unavailable() -> str:
    """Why emulated hosts cannot be made here ('' when they can)."""
    if shutil.which('ip') is None:
        return 'iproute2 (the ip command) is not installed'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'uaman-probe-{uuid.uuid4().hex[:8]}'
    try:
        _ip('netns', 'add', probe)
    except RuntimeError as exc:
        return f'cannot create a network namespace: {exc}'
    try:
        _ip('-n', probe, 'link', 'add', 'v0', 'type', 'veth', 'peer', 'name', 'v1')
    except RuntimeError as exc:
        return f'cannot create a veth link: {exc}'
    finally:
        subprocess.run(['ip', 'netns', 'del', probe], capture_output=True)
    return ''


class Hosts:
    """Hosts ``names`` joined by one bridged link each; a context manager.

    ``hosts.run_args(name)`` prefixes a command to run it on that host;
    ``hosts.address(name)`` is its IPv4 address.
    """

    def __init__(self, names: Sequence[str]) -> None:
        if len(names) > 250:
            raise ValueError('at most 250 hosts')
        self.names = list(names)
        self.tag = uuid.uuid4().hex[:8]
        self.bridge_ns = f'uaman-{self.tag}-bridge'
        self.namespaces = {n: f'uaman-{self.tag}-{n}' for n in self.names}
        self._made: list[str] = []

    def address(self, name: str) -> str:
        return SUBNET + str(self.names.index(name) + 1)

    def run_args(self, name: str) -> list[str]:
        return ['ip', 'netns', 'exec', self.namespaces[name]]

    def __enter__(self) -> 'Hosts':
        try:
            self._create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _create(self) -> None:
        br = self.bridge_ns
        _ip('netns', 'add', br)
        self._made.append(br)
        _ip('-n', br, 'link', 'set', 'lo', 'up')
        # no IGMP snooping: DDS discovery multicast reaches every port
        _ip('-n', br, 'link', 'add', 'br0', 'type', 'bridge', 'mcast_snooping', '0')
        _ip('-n', br, 'link', 'set', 'br0', 'up')
        for i, name in enumerate(self.names):
            ns = self.namespaces[name]
            _ip('netns', 'add', ns)
            self._made.append(ns)
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', ns, 'link', 'add', 'eth0', 'type', 'veth', 'peer', 'name', f'p{i}', 'netns', br)
            _ip('-n', br, 'link', 'set', f'p{i}', 'master', 'br0', 'up')
            _ip('-n', ns, 'addr', 'add', f'{self.address(name)}/24', 'dev', 'eth0')
            _ip('-n', ns, 'link', 'set', 'eth0', 'up')
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')

    def close(self) -> None:
        """Delete the namespaces (their links go with them)."""
        for ns in reversed(self._made):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)
        self._made.clear()
