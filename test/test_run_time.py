"""What may not change or hang while the nodes run: fixed parameters, bounded waits, the stop."""

from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from support.plant_probes import controller_probe, plant_node  # noqa: E402
from support.waiting import spin_until  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _node(name: str, ctx, tmp_path: Path):
    """One uaman node of ``name``, as uaman run starts it (real time: use_sim_time false)."""
    if name == 'plant':
        from uaman_ros.plant_node import PlantNode
        return PlantNode(context=ctx)
    if name == 'trajectory':
        from uaman_ros.trajectory_node import TrajectoryNode
        return TrajectoryNode(context=ctx)
    if name == 'controller':
        from uaman_ros.controller_node import ControllerNode
        return ControllerNode(context=ctx)
    if name == 'markers':
        from uaman_ros.markers_node import MarkersNode
        return MarkersNode(context=ctx)
    from uaman_ros.recorder_node import RecorderNode
    return RecorderNode(context=ctx)


@pytest.mark.parametrize('name', ['plant', 'trajectory', 'controller', 'markers', 'recorder'])
def test_use_sim_time_is_refused_at_run_time(ros, tmp_path, name):
    """Use sim time is refused at run time."""
    # ["plant", "use_sim_time", true] in real time: the plant stopped stepping without a word and
    # the run failed 80 s later; now every node refuses it with the reason, as `ros2 param set` asks
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', f'recorder:bag:={tmp_path / "bag"}'])
    node = _node(name, ctx, tmp_path)
    client_node = rclpy.create_node('param_client', context=ctx)
    ex.add_node(node)
    ex.add_node(client_node)
    client = AsyncParameterClient(client_node, name)
    assert spin_until(ex, client.services_are_ready)

    def call(params):
        fut = client.set_parameters(params)
        assert spin_until(ex, fut.done)
        return fut.result().results

    res = call([Parameter('use_sim_time', value=True)])
    assert not res[0].successful
    assert 'use_sim_time cannot change at run time' in res[0].reason and '--mode' in res[0].reason
    assert node.get_parameter('use_sim_time').value is False
    assert not node.get_clock().ros_time_is_active  # the clock the loop runs on is unchanged
    assert call([Parameter('use_sim_time', value=False)])[0].successful  # the same value: no change
    if name == 'controller':  # one by one (as `ros2 param set` sends them): the gain is still taken
        res = call([Parameter('use_sim_time', value=True), Parameter('eta', value=2.5)])
        assert [r.successful for r in res] == [False, True] and node.law.eta == 2.5
    assert node.get_parameter('use_sim_time').value is False
    client_node.destroy_node()
    node.close()
    node.destroy_node()


# -- start-up: every wait has a bound --------------------------------------------------

@pytest.mark.parametrize('override, controller, missing', [
    ('torque_source:=nobody', 'controller', "missing 'nobody' (torque_source) publishing /torque and taking "
                                            '/state'),
    ('wait_for:=nobody', 'controller', "missing 'nobody' (wait_for) taking /state"),
    ('wait_for:=recorder', None, 'missing a controller publishing /torque and taking /state, '
                                 "'recorder' (wait_for) taking /state"),
])
def test_a_plant_waiting_for_a_node_that_never_comes_gives_up_naming_it(ros, override, controller, missing):
    """A plant waiting for a node that never comes gives up naming it."""
    # `plant.torque_source: nobody` or `wait_for: nobody` waited for ever
    import time
    t0 = time.monotonic()
    ctx, ex, plant = plant_node(ros, override, 'startup_timeout:=1.5')
    other = controller_probe(ctx, ex, controller)[0] if controller else None
    assert spin_until(ex, lambda: plant.done, 10.0)
    assert 1.5 <= time.monotonic() - t0 < 10.0 and not plant.started and plant.exit_code == 1
    assert missing in plant.not_started and 'startup_timeout' in plant.not_started
    assert plant.stats()['not_started'] == plant.not_started
    if other is not None:
        other.destroy_node()
    plant.destroy_node()


def test_a_run_naming_a_controller_that_never_comes_fails_in_bounded_time(domain, tmp_path):
    """A run naming a controller that never comes fails in bounded time."""
    import time
    from uaman_config.config import load_config
    from uaman_tools.runner import run
    cfg = load_config(CONFIG / 'acrobot.yaml')
    cfg = cfg.with_overrides('plant', torque_source='nobody', startup_timeout=3.0)
    t0 = time.monotonic()
    rep = run(cfg, out=tmp_path, mode='lockstep', duration=1.0, domain=domain, log=lambda *a: None)
    assert time.monotonic() - t0 < 40.0  # the plant's bound, the ordered stop, not the runner's limit
    assert not rep.ok and 'plant' in rep.failed
    line = [m for m in rep.messages if m.startswith('plant exited with code 1')]
    assert line and "not started after 3 s (startup_timeout): missing 'nobody' (torque_source)" in line[0]


# -- the stop: the gains' worker and every child end with their node ---------------------

def _children(pid: int) -> list[int]:
    """Return the processes whose parent is ``pid`` (from /proc)."""
    out = []
    for d in Path('/proc').iterdir():
        try:
            if d.name.isdigit() and int((d / 'stat').read_text().rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(d.name))
        except (OSError, IndexError, ValueError):
            continue
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
    except OSError:
        return ''


def test_the_controller_stops_on_the_first_signal_while_its_worker_cannot_run(domain, tmp_path):
    """The controller stops on the first signal while its worker cannot run."""
    # beside two busy loops the controller did not stop on SIGINT: its exit waited for the gains'
    # worker (nice 10, starved), the runner killed it (-9) and the run failed with 5 leaked
    # semaphores. A stopped worker is the starved one at its limit
    import os
    import signal
    import subprocess
    import sys
    import time
    from support.waiting import wait_for
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = tmp_path / 'controller.log'
    with open(log, 'w') as f:
        proc = subprocess.Popen([sys.executable, '-m', 'uaman_ros.controller_node', '--ros-args',
                                 '--params-file', str(CONFIG / 'acrobot_tvlqr.yaml'), '-p', 'duration:=1.0'],
                                env=env, stdout=f, stderr=subprocess.STDOUT)
    workers: list[int] = []
    try:
        assert wait_for(lambda: workers.extend(p for p in _children(proc.pid) if 'spawn_main' in _cmdline(p))
                        or workers, 180.0), log.read_text()
        assert wait_for(lambda: 'gains cover' in log.read_text(), 60.0)
        os.kill(workers[0], signal.SIGSTOP)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30.0)
        stopped = time.monotonic() - t0
    finally:
        for pid in [proc.pid, *workers]:
            if _cmdline(pid):  # still there: end what this test started
                os.kill(pid, signal.SIGKILL)
        proc.wait()
    text = log.read_text()
    print(f'controller stopped {stopped:.2f} s after SIGINT, its worker stopped (SIGSTOP)')
    assert code == 0 and stopped < 10.0, text  # within the runner's SIGINT wait (10 s)
    assert not _cmdline(workers[0])  # the worker is gone with it
    assert 'leaked' not in text


def test_a_realtime_run_beside_a_busy_loop_is_not_failed_on_its_way_out(domain, tmp_path):
    """A realtime run beside a busy loop is not failed on its way out."""
    import subprocess
    import sys
    from uaman_config.config import load_config
    from uaman_tools.runner import run
    busy = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        rep = run(load_config(CONFIG / 'acrobot_tvlqr.yaml'), out=tmp_path, mode='realtime', duration=3.0,
                  domain=domain, log=lambda *a: None)
    finally:
        busy.kill()
        busy.wait()
    print('run:', rep.ok, rep.failed, rep.messages)
    text = (tmp_path / 'controller.log').read_text()
    assert rep.exit_codes['controller'] == 0 and 'controller' not in rep.failed, rep.messages
    assert 'leaked' not in text
    # what the machine's share can still fail (the loop's pace, the watchdog), never the stop
    assert set(rep.failed) <= {'pace', 'control'}, rep.messages


def test_a_lockstep_stall_names_the_stray_that_holds_the_loop(ros):
    """A lockstep stall names the stray that holds the loop."""
    # a stray that only opens a `state` publisher stalled the run 30 s, saying nothing of it: the
    # controller refuses every state while another endpoint is there; the plant now names it
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    # stall_timeout 4.5 s: the resend (at LOCKSTEP_RESEND, 2 s) is decided by a 0.5 s timer, which a
    # loaded machine delays; with 2.5 s its one chance could come after the stall (a CI run)
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep', 'stall_timeout:=4.5')
    probe, pub, _, _ = controller_probe(ctx, ex)
    assert spin_until(ex, lambda: plant.started, 20.0)
    pub.publish(Float64(data=0.0))
    assert spin_until(ex, lambda: plant.k == 1)
    said = []
    log = plant.get_logger()
    plant.get_logger = lambda: type('Log', (), {'warn': said.append, 'error': said.append,
                                                'info': log.info})()
    stray = rclpy.create_node('stray', context=ctx)
    stray.create_publisher(JointState, 'state', QOS_STREAM)  # opened, never sends
    ex.add_node(stray)
    assert spin_until(ex, lambda: plant.done, 20.0)
    assert plant.loop.stalled is not None
    for text in (plant.loop.stalled['reason'], *[m for m in said if 'sending it again' in m]):
        assert "'stray' also publishing on /state" in text and 'DDS lease' in text, text
    assert any('sending it again' in m for m in said)
    stray.destroy_node()
    probe.destroy_node()
    plant.destroy_node()


def test_a_controller_without_a_reference_says_so_and_the_plant_names_why(ros, monkeypatch):
    """A controller without a reference says so and the plant names why."""
    # the controller takes states only once it holds a reference sample: without a trajectory node
    # both waited, the plant asking for "a node that does both" and the controller saying nothing
    import time
    from uaman_ros import controller_node
    from uaman_ros.plant_node import PlantNode
    monkeypatch.setattr(controller_node, 'WAIT_REPORT', 0.3)
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', 'plant:startup_timeout:=2.0'])
    t0 = time.monotonic()
    plant = PlantNode(context=ctx)
    ctl = controller_node.ControllerNode(context=ctx)
    said = []
    log = ctl.get_logger()
    ctl.get_logger = lambda: type('Log', (), {'warn': said.append, 'info': log.info, 'error': log.error})()
    ex.add_node(plant)
    ex.add_node(ctl)
    assert spin_until(ex, lambda: plant.done, 15.0) and 2.0 <= time.monotonic() - t0
    assert "'controller' publishes /torque but takes no /state" in plant.not_started, plant.not_started
    assert 'is the trajectory node there?' in plant.not_started
    line = [m for m in said if m.startswith('no reference sample after')]
    assert line and "/reference published by nobody; waiting for 'trajectory'" in line[-1], said
    ctl.close()
    ctl.destroy_node()
    plant.destroy_node()


def test_a_realtime_watchdog_trip_names_the_stray_in_the_graph(ros):
    """A realtime watchdog trip names the stray in the graph."""
    # real time: a stray on `state` makes the controller refuse every state, the plant's watchdog
    # trips; the trip's log line and the plant's statistics (the run's "control" message) name it
    import time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    ctx, ex, plant = plant_node(ros, 'mode:=realtime', 'duration:=20.0')
    probe, torque, _, _ = controller_probe(ctx, ex)

    def answer(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            torque.publish(Float64(data=0.0))
            ex.spin_once(timeout_sec=0.002)
    assert spin_until(ex, lambda: plant.started, 20.0)
    answer(0.5)
    stray = rclpy.create_node('stray', context=ctx)
    stray.create_publisher(JointState, 'state', QOS_STREAM)  # opened, never sends
    ex.add_node(stray)
    answer(1.0)  # the graph shows it; the torque goes on (a state stray does not touch the torque pin)
    trips = plant.loop.watchdog.trips
    assert spin_until(ex, lambda: plant.loop.watchdog.trips > trips, 5.0)  # the controller went silent
    held = plant.stats()['held_by']
    assert held and "'stray' also publishing on /state" in held, held
    stray.destroy_node()
    probe.destroy_node()
    plant.destroy_node()
