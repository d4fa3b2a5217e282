"""``uaman run`` as a process meeting signals: it never leaves its nodes behind (issue 17, item 7)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')
import rclpy.executors  # noqa: E402,F401  (the ros fixture's executors)

from uaman_bags import read_bag  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parent.parent / 'config'


def _nodes_of(params: Path) -> list[int]:
    """Return the PIDs of the processes started with this run's parameter file (its nodes)."""
    pids = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / 'cmdline').read_bytes().split(b'\0')
            except OSError:
                continue
            if str(params).encode() in cmd:
                pids.append(int(d.name))
    return pids


def _alive(pids: list[int]) -> list[int]:
    out = []
    for pid in pids:
        try:
            state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            continue
        if state != 'Z':
            out.append(pid)
    return out


def _start(tmp_path: Path, domain: int) -> tuple[subprocess.Popen, Path]:
    """Start a real-time run of 30 s and wait until its plant is running.

    tvlqr, which tracks however late the loop's steps: the run is still going when the
    test acts (the paper's law fell at 1.4 s once, on a slow machine, before the signals).
    """
    out = tmp_path / 'run'
    config = CONFIG / 'acrobot_tvlqr.yaml'
    proc = subprocess.Popen([sys.executable, '-m', 'uaman_tools.cli', 'run', str(config),
                             '--mode', 'realtime', '--duration', '30', '--domain', str(domain),
                             '--out', str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        log = out / 'plant.log'
        if log.exists() and 'starting' in log.read_text() and len(_nodes_of(out / 'params.yaml')) == 4:
            break
        assert proc.poll() is None, proc.stdout.read().decode()
        time.sleep(0.2)
    time.sleep(2.0)  # the plant steps, the recorder writes
    return proc, out


def _cleanup(pids: list[int]) -> None:
    for pid in _alive(pids):
        os.kill(pid, signal.SIGKILL)


def _wait_gone(pids: list[int], timeout: float) -> list[int]:
    end = time.monotonic() + timeout
    while _alive(pids) and time.monotonic() < end:
        time.sleep(0.1)
    return _alive(pids)


def test_kill_9_of_the_runner_takes_its_nodes_and_the_bag_is_closed(domain, tmp_path):
    """Kill 9 of the runner takes its nodes and the bag is closed."""
    proc, out = _start(tmp_path, domain)
    pids = _nodes_of(out / 'params.yaml')
    try:
        assert len(pids) == 4
        proc.kill()
        proc.wait()
        left = _wait_gone(pids, 30.0)
        assert not left, f'nodes left running after kill -9 of uaman run: {left}'
        # the recorder got SIGINT (parent-death signal) and closed its bag itself
        assert (out / 'bag' / 'metadata.yaml').exists()
        rec = read_bag(out / 'bag')
        assert rec.counts['/state'] > 0
    finally:
        _cleanup(pids)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['INT-INT', 'TERM-TERM'])
def test_a_second_signal_hurries_the_stop_and_the_recorder_still_closes_the_bag(domain, tmp_path, sig):
    """A second signal hurries the stop and the recorder still closes the bag."""
    proc, out = _start(tmp_path, domain)
    pids = _nodes_of(out / 'params.yaml')
    try:
        assert len(pids) == 4
        proc.send_signal(sig)
        time.sleep(0.3)
        proc.send_signal(sig)
        text = proc.communicate(timeout=60)[0].decode()
        assert not _wait_gone(pids, 10.0), text
        assert (out / 'bag' / 'metadata.yaml').exists(), text
        assert read_bag(out / 'bag').counts['/state'] > 0
        assert 'interrupted' in text
    finally:
        _cleanup(pids)


# -- one run per domain (issue 17, item 8) -------------------------------------------

def test_a_domain_with_another_runs_nodes_is_refused_before_anything_starts(ros, domain, tmp_path, capsys):
    """A domain with another run's nodes is refused before anything starts, naming every one of them."""
    from uaman_tools.cli import main

    ctx, _ = ros()
    other = rclpy.create_node('plant', context=ctx)  # another run's plant
    second = rclpy.create_node('trajectory', context=ctx)  # and its trajectory: both named
    try:
        out = tmp_path / 'run'
        t0 = time.monotonic()
        rc = main(['run', str(CONFIG / 'acrobot.yaml'), '--domain', str(domain), '--out', str(out),
                   '--duration', '0.5'])
        print(f'domain check with another run there: {time.monotonic() - t0:.2f} s')
        err = capsys.readouterr().err
        assert rc == 2
        assert f'ROS_DOMAIN_ID={domain} is in use: nodes plant, trajectory already run there' in err
        assert not out.exists()
    finally:
        other.destroy_node()
        second.destroy_node()


def test_a_free_domain_is_picked_and_costs_no_graph_wait(ros, domain):
    """A free domain is picked and costs no graph wait."""
    from uaman_tools.domains import check_domain, domain_participants, pick_domain

    assert domain_participants(domain) == 0
    t0 = time.monotonic()
    assert check_domain(domain, ('plant',)) == []
    print(f'domain check of a free domain: {1e3 * (time.monotonic() - t0):.2f} ms')
    ctx, _ = ros()
    node = rclpy.create_node('observer', context=ctx)  # a participant on the domain
    assert domain_participants(domain) >= 1
    free = next(d for d in range(85, 102) if d != domain and not domain_participants(d))
    assert pick_domain([domain, free]) == free
    with pytest.raises(RuntimeError, match='no free ROS domain'):
        pick_domain([domain])
    assert check_domain(domain, ('plant',)) == ['observer']  # an observer: said, not refused
    node.destroy_node()


def test_two_runs_started_at_once_on_one_domain_never_both_wait(tmp_path, domain):
    """Issue 24, item 5: one run takes the domain, the other is refused at once naming it; none hangs."""
    args = [sys.executable, '-m', 'uaman_tools.cli', 'run', str(CONFIG / 'acrobot.yaml'), '--duration', '1',
            '--domain', str(domain)]
    procs = [subprocess.Popen([*args, '--out', str(tmp_path / f'run{i}')], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    done = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], done
    refused = next(err for (out, err), p in zip(done, procs) if p.returncode == 2)
    assert f'ROS_DOMAIN_ID={domain} is in use by another uaman run on this host: its plant (pid' in refused
    assert len(refused.strip().splitlines()) == 1
