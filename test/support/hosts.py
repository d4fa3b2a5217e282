"""Emulated hosts on one machine, for tests and benchmarks that cross a network.

Each host is a Linux network namespace with one interface ``eth0`` (a veth
link) on a bridge that lives in a namespace of its own, so nothing is added
to the machine's own network. Addresses are 10.213.0.1, .2, ... /24 inside
those namespaces only. Needs root and iproute2 (``ip netns``, ``ip link``).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ['HostRun', 'Hosts', 'hosts_unavailable', 'run_on_hosts', 'uaman_command']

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
        """Return the IP address of host ``name`` in the emulated subnet."""
        return SUBNET + str(self.names.index(name) + 1)

    def run_args(self, name: str) -> list[str]:
        """Return the command prefix that runs a program inside host ``name``'s namespace."""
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


@dataclass
class HostRun:
    """What one host's ``uaman run --only`` did: exit code, its run.json (None if none), its output."""

    code: int | None
    run: dict | None
    output: str


def uaman_command() -> list[str]:
    """Return the ``uaman`` console script next to this Python, else ``python -m uaman_tools.cli``."""
    script = Path(sys.executable).parent / 'uaman'
    return [str(script)] if script.exists() else [sys.executable, '-m', 'uaman_tools.cli']


def run_on_hosts(layout: Mapping[str, str], config: str | Path, out: Path, *, mode: str = 'lockstep',
                 duration: float | None = None, domain: int | None = None, transports: str | None = 'UDPv4',
                 qdisc: Mapping[str, str] | None = None, record: bool = True,
                 timeout: float = 300.0) -> dict[str, HostRun]:
    """One ``uaman run CONFIG --only NODES`` per emulated host of ``layout`` (host: NODES).

    Every host gets the same config, ``--domain`` (default random in 101..200)
    and ``--discovery SUBNET``; ``transports`` is FASTDDS_BUILTIN_TRANSPORTS
    (UDPv4: real UDP, no shared memory across the namespaces; None: Fast DDS's
    default). The host that starts the recorder (or the plant's host when no
    host lists the recorder) records to out/<host>/bag, unless not ``record``.
    ``qdisc``: host: a tc
    qdisc for its eth0 (e.g. 'tbf rate 5mbit burst 16kb latency 50ms'). The
    run ends with the plant's runner; the others are then interrupted (SIGINT),
    as one would press Ctrl-C on the other machines.
    """
    from uaman_tools.domains import node_env  # not at import: the hosts need no ROS

    domain = random.randint(101, 200) if domain is None else domain
    env = node_env(domain, 'SUBNET')
    if transports:
        env['FASTDDS_BUILTIN_TRANSPORTS'] = transports
    nodes = {h: [n.strip() for n in v.split(',')] for h, v in layout.items()}
    plant_host = next(h for h, v in nodes.items() if 'plant' in v)
    recorder_host = next((h for h, v in nodes.items() if 'recorder' in v), plant_host)
    procs: dict[str, subprocess.Popen] = {}
    outputs: dict[str, str] = {}
    with Hosts(list(layout)) as hosts:
        for host, q in (qdisc or {}).items():
            subprocess.run([*hosts.run_args(host), 'tc', 'qdisc', 'add', 'dev', 'eth0', 'root', *q.split()],
                           check=True, capture_output=True)
        try:
            for host, v in layout.items():
                args = [*uaman_command(), 'run', str(config), '--only', v, '--mode', mode,
                        '--domain', str(domain), '--discovery', 'SUBNET', '--out', str(out / host)]
                if duration is not None:
                    args += ['--duration', str(duration)]
                here = record and host == recorder_host
                args += ['--bag', str(out / host / 'bag')] if here else ['--no-bag']
                procs[host] = subprocess.Popen([*hosts.run_args(host), *args], env=env, text=True,
                                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            outputs[plant_host] = procs[plant_host].communicate(timeout=timeout)[0]
        finally:
            for host, p in procs.items():
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for host, p in procs.items():
                if host in outputs:
                    continue
                try:
                    text = p.communicate(timeout=60)[0]
                except subprocess.TimeoutExpired:
                    p.kill()
                    text = p.communicate()[0]
                outputs[host] = text or ''
    result = {}
    for host, p in procs.items():
        f = out / host / 'run.json'
        result[host] = HostRun(p.returncode, json.loads(f.read_text()) if f.exists() else None, outputs[host])
    return result
