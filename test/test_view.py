"""The Foxglove view: scene, decimation, parameters, the sink, bags, and a run seen by a real client.

The real client is @foxglove/ws-protocol's FoxgloveClient (npm, run by node),
installed by .ci/run with ``npm ci --prefix test/support/foxglove_client``;
without node or that folder the tests that need it skip and say why.
"""

import contextlib
import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uaman_ros.view import (CHANNELS, SCHEMAS, TORQUE_SCALE, Decimator, Frame, ParameterGate, Sink,
                            arm_transforms, run_time_parameters, scene_points, start_server, torque_arrow)
from uaman_sim.kinematics import chain, to_world

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / 'test' / 'support' / 'foxglove_client'
CONFIG = ROOT / 'config' / 'acrobot_tvlqr.yaml'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _client_missing() -> str:
    if shutil.which('node') is None:
        return 'node is not on the PATH: the real Foxglove client (@foxglove/ws-protocol) runs on node'
    if not (CLIENT / 'node_modules' / '@foxglove' / 'ws-protocol').is_dir():
        return (f'@foxglove/ws-protocol is not installed: npm ci --prefix {CLIENT.relative_to(ROOT)} '
                '(.ci/run does it)')
    return ''


# -- the mathematics of the picture and the decimation (no ROS, no server) ------------------

@pytest.mark.parametrize('rate, expected', [(50.0, 50), (100.0, 100), (1000.0, 1000), (33.0, 33)])
def test_the_decimator_passes_one_sample_per_period_of_the_samples_clock(rate, expected):
    """The decimator passes one sample per period of the samples clock."""
    d = Decimator(rate)
    passed = [k for k in range(1000) if d.due(k * 1_000_000)]  # 1 s at 1 kHz
    assert len(passed) == expected
    assert passed[0] == 0


def test_the_decimator_starts_over_when_the_stamps_go_back():
    """The decimator starts over when the stamps go back."""
    d = Decimator(10.0)
    assert d.due(0) and not d.due(50_000_000) and d.due(100_000_000)
    assert d.due(0)  # the next run


@pytest.mark.parametrize('rate', [0.0, -1.0, math.nan, math.inf])
def test_a_decimation_rate_must_be_positive(rate):
    """A decimation rate must be positive."""
    with pytest.raises(ValueError, match='> 0 Hz'):
        Decimator(rate)


def _rotate(q: tuple[float, float, float, float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@pytest.mark.parametrize('model, along2', [('acrobot', np.array([0.0, 0.0, -1.0])),
                                           ('planar', np.array([1.0, 0.0, 0.0]))])
@pytest.mark.parametrize('q', [(0.0, 0.0), (0.3, 2.9), (-1.2, 0.7), (3.0, -2.5)])
def test_the_joint_frames_put_the_elbow_and_the_tip_where_the_kinematics_does(model, along2, q):
    """The joint frames put the elbow and the tip where the kinematics does."""
    lengths = (0.8, 1.3)
    (_, c1, t1, r1), (_, c2, t2, r2) = arm_transforms(q, model=model, lengths=lengths)
    assert (c1, c2) == ('link1', 'link2')
    elbow = np.array(t1) + _rotate(r1, np.array(t2))  # frame 2's origin in the world
    tip = elbow + _rotate(r1, _rotate(r2, lengths[1] * along2))
    pts = to_world(chain(np.array(q), model=model, lengths=lengths), model=model)
    np.testing.assert_allclose(elbow, pts[1], atol=1e-12)
    np.testing.assert_allclose(tip, pts[2], atol=1e-12)
    np.testing.assert_allclose(scene_points(q, model=model, lengths=lengths), pts, atol=0)


@pytest.mark.parametrize('model, joint', [('acrobot', 1), ('planar', 0)])
@pytest.mark.parametrize('u', [1.5, -0.4, 0.0])
def test_the_torque_arrow_starts_at_the_actuated_joint_along_its_axis(model, joint, u):
    """The torque arrow starts at the actuated joint along its axis."""
    x = (0.4, 2.6, 0.0, 0.0)
    origin, direction, length, q = torque_arrow(x, u, model=model, lengths=(1.0, 0.7))
    np.testing.assert_allclose(origin, scene_points(x, model=model, lengths=(1.0, 0.7))[joint], atol=0)
    axis = np.array([0.0, 1.0, 0.0]) if model == 'acrobot' else np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(direction, axis if u >= 0 else -axis)
    np.testing.assert_allclose(_rotate(q, np.array([1.0, 0.0, 0.0])), direction, atol=1e-12)
    assert length == abs(u) * TORQUE_SCALE


def test_a_frame_is_logged_on_its_channels_and_a_broken_one_is_refused():
    """A frame is logged on its channels and a broken one is refused."""
    foxglove = pytest.importorskip('foxglove')
    from uaman_ros.view import Channels
    ch = Channels(foxglove.Context(), model='planar', lengths=(1.0, 1.0))
    for r in ((0.1, 0.2, 0.0, 0.0), None):
        ch.log_frame(Frame(t_ns=7, x=(0.0, 0.1, 0.0, 0.0), r=r, u=math.nan, switching=None, scene=True,
                           plot=True))
    assert ch.logged == 2
    with pytest.raises(TypeError):
        ch.log_frame(Frame(t_ns=7, x=None, r=None, u=0.0, switching=None, scene=False, plot=True))


def test_the_served_parameters_are_the_controllers_run_time_ones():
    """The served parameters are the controllers run time ones."""
    served = run_time_parameters()
    expected = {'law', 'gamma', 'alpha', 'eta', 'torque_limit', 'boundary_layer', 'q_weights', 'r_weight'}
    assert expected <= set(served)
    assert not {'dt', 'model', 'priority', 'model_error'} & set(served)
    assert all(not p.read_only for p in served.values())


@pytest.mark.parametrize('name, value, reason', [
    ('/plant.dt', 0.002, 'only /controller parameters can be set from the view'),
    ('/recorder.bag', 'x', 'not /recorder'),
    ('eta', 1.0, 'a name without a node'),
    ('/controller.gama', 1.0, "no run-time parameter 'gama' (did you mean 'gamma'?)"),
    ('/controller.dt', 0.002, 'read-only at run time'),
    ('/controller.eta', 'fast', 'eta must be a float, got str'),
    ('/controller.eta', True, 'eta must be a float, got bool'),
    ('/controller.q_weights', [1, 'a', 0, 0], 'must be a list of numbers'),
    ('/controller.eta', None, 'no value given'),
])
def test_the_gate_refuses_what_is_not_the_controllers_with_the_reason(name, value, reason):
    """The gate refuses what is not the controllers with the reason."""
    got = ParameterGate().check(name, value)
    assert isinstance(got, str) and reason in got and got.startswith(name)


@pytest.mark.parametrize('name, value, expected', [
    ('/controller.eta', 2, ('eta', 2.0)),  # JSON has no 2.0: an integer for a double is that double
    ('/controller.eta', -1.0, ('eta', -1.0)),  # ranges are the controller's to refuse
    ('/controller.law', 'paper', ('law', 'paper')),
    ('/controller.q_weights', [1, 1, 0.5, 0], ('q_weights', [1.0, 1.0, 0.5, 0.0])),
])
def test_the_gate_passes_the_rest_on_as_the_controller_declares_it(name, value, expected):
    """The gate passes the rest on as the controller declares it."""
    got = ParameterGate().check(name, value)
    assert got == expected and type(got[1]) is type(expected[1])


@pytest.mark.parametrize('name, value, expected', [
    ('/my_controller.kp', 1, ('kp', 1.0)),  # a parameter of its own takes the kind of the value held
    ('/my_controller.weights', [1, 0.5], ('weights', [1.0, 0.5])),
    ('/my_controller.mode', 'hold', ('mode', 'hold')),
    ('/my_controller.eta', 2, ('eta', 2.0)),  # one of uaman's names keeps uaman's kind
    ('/my_controller.kp', 'fast', ('kp', 'fast')),  # another kind is the node's to refuse
    ('/my_controller.eta', 'fast', 'eta must be a float, got str'),
    ('/my_controller.gamma', 1.0, "/my_controller does not declare 'gamma'"),
    ('/my_controller.kpp', 1.0, "no run-time parameter 'kpp' (did you mean 'kp'?)"),
    ('/my_controller.dt', 0.01, 'read-only at run time'),
    ('/my_controller.use_sim_time', True, "no run-time parameter 'use_sim_time'"),
])
def test_the_gate_serves_an_external_controllers_own_parameters(name, value, expected):
    """The gate serves an external controller's own parameters, in the kind of the value it holds."""
    declared = {'kp': 4.0, 'weights': [0.5, 0.5], 'mode': 'track', 'eta': 1.0}
    got = ParameterGate('my_controller').check(name, value, declared=declared)
    if isinstance(expected, str):
        assert isinstance(got, str) and expected in got and got.startswith(name)
    else:
        assert got == expected and type(got[1]) is type(expected[1])


def _view(ctx, **values):
    """Return a view node on ``ctx``: a free port, no diagnostics, ``values`` as its other parameters."""
    from rclpy.parameter import Parameter

    from uaman_ros.view_node import ViewNode
    values = {'port': _free_port(), 'diagnostics': False} | values
    return ViewNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


@contextlib.contextmanager
def _spun(executor, controller, view):
    """Spin the controller and the view on one thread; close the view and shut down after."""
    for node in (controller, view):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        yield
    finally:
        view.close()
        executor.shutdown()


@pytest.mark.nodes
def test_a_view_that_saw_some_declarations_only_asks_the_controller_for_the_rest(ros):
    """A view that saw some declarations only asks the controller for the rest."""
    from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterEvent
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from uaman_config.params import NODES
    from uaman_ros.ros_params import ParameterSet
    ctx, executor = ros()
    controller = Node('controller', context=ctx)
    ParameterSet(controller, NODES['controller'])
    view = _view(ctx)
    # the view joined as the controller declared law: the event of eta and the rest came before
    view.destroy_timer(view._fetch_timer)
    view.on_parameter_event(ParameterEvent(node='/controller', new_parameters=[
        ParameterMsg(name='law', value=Parameter('law', value='sliding').to_parameter_msg().value)]))
    with _spun(executor, controller, view):
        got = {p.name: p.get_value() for p in view.get_for_client([])}
    assert set(got) == {f'/controller.{n}' for n in view.gate.params}
    assert got['/controller.law'] == 'sliding'  # an event's value is not overwritten by an older answer
    assert got['/controller.eta'] == controller.get_parameter('eta').value


@pytest.mark.nodes
def test_a_foreign_controller_is_served_the_parameters_it_declares(ros):
    """A foreign controller is served the parameters it declares (its own, uaman's names), set through it."""
    from foxglove import Parameter as FoxParameter
    from rclpy.node import Node
    ctx, executor = ros()
    controller = Node('my_controller', context=ctx)  # a user's node: gains of its own, one uaman name
    controller.declare_parameter('kp', 4.0)
    controller.declare_parameter('eta', 2.5)
    controller.declare_parameter('blob', [b'a'])  # a byte array: the protocol's parameters carry none
    view = _view(ctx, controller_name='my_controller')
    with _spun(executor, controller, view):
        got = {p.name: p.get_value() for p in view.get_for_client([])}
        known = view._known()
        answered = {p.name: p.get_value() for p in view.set_for_client([
            FoxParameter('/my_controller.kp', value=1), FoxParameter('/my_controller.gamma', value=1.0)])}
        kp = controller.get_parameter('kp').value
    assert got == {'/my_controller.eta': 2.5, '/my_controller.kp': 4.0}  # not use_sim_time, not blob
    assert known  # the view asks no more: the rest are not declared
    assert kp == 1.0 and answered == {'/my_controller.kp': 1.0, '/my_controller.gamma': None}
    assert view.counts['parameter_sets'] == 1 and view.counts['parameter_refusals'] == 1


@pytest.mark.nodes
def test_a_controller_without_parameter_services_makes_one_get_wait_not_every_one(ros, monkeypatch):
    """A controller without parameter services makes one get wait, not every one."""
    from rclpy.node import Node

    import uaman_ros.view_node as view_node
    monkeypatch.setattr(view_node, 'REQUEST_TIMEOUT', 0.5)
    ctx, executor = ros()
    controller = Node('controller', context=ctx, start_parameter_services=False)
    view = _view(ctx)
    view.destroy_timer(view._fetch_timer)
    calls = []
    call = view._call

    def counted(request, *, timeout):
        calls.append(timeout)
        return call(request, timeout=timeout)
    view._call = counted
    with _spun(executor, controller, view):
        first = view.get_for_client([])
        asked = len(calls)
        second = view.get_for_client([])
    assert first == [] and second == []
    assert asked >= 1 and len(calls) == asked  # the second get answered what the view holds at once


def test_the_sink_never_makes_the_caller_wait_for_a_stuck_logger():
    """The sink never makes the caller wait for a stuck logger."""
    release = threading.Event()
    logged = []

    def stuck(item):
        release.wait()
        logged.append(item)
    sink = Sink(stuck, limit=100)
    putter = threading.Thread(target=lambda: [sink.put(i) for i in range(10_000)])
    putter.start()
    putter.join(timeout=20.0)
    assert not putter.is_alive(), 'put waited for the logger'
    assert sink.dropped >= 10_000 - 100 - 1
    release.set()
    sink.close()
    assert logged[-1] == 9_999 and len(logged) == 10_000 - sink.dropped


def test_the_sink_counts_a_failing_log_and_goes_on():
    """The sink counts a failing log and goes on."""
    done = []

    def log(item):
        if item == 1:
            raise TypeError('not a frame')
        done.append(item)
    sink = Sink(log)
    for i in range(3):
        sink.put(i)
    sink.close()
    assert done == [0, 2] and sink.errors == 1 and 'not a frame' in sink.error


def test_the_json_schemas_describe_every_json_channel():
    """The JSON schemas describe every JSON channel."""
    assert set(SCHEMAS) | {'/uaman/scene', '/uaman/tf'} == set(CHANNELS)
    for topic, schema in SCHEMAS.items():
        assert schema['type'] == 'object' and 't' in schema['required'], topic


# -- the server: a port in use --------------------------------------------------------------

def test_a_port_in_use_is_one_clear_line():
    """A port in use is one clear line."""
    foxglove = pytest.importorskip('foxglove')
    port = _free_port()
    first = start_server(host='127.0.0.1', port=port, context=foxglove.Context())
    try:
        with pytest.raises(RuntimeError) as exc:
            start_server(host='127.0.0.1', port=port, context=foxglove.Context())
        text = str(exc.value)
        assert '\n' not in text and f'127.0.0.1:{port}' in text and 'in use' in text
    finally:
        first.stop()


def test_uaman_run_view_on_a_port_in_use_refuses_before_starting_anything(tmp_path):
    """Uaman run view on a port in use refuses before starting anything."""
    from uaman_tools.cli import main
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = main(['run', str(CONFIG), '--view', str(port), '--out', str(tmp_path / 'run')])
    assert code == 2
    assert not (tmp_path / 'run').exists()  # nothing started, nothing written


@pytest.mark.parametrize('argv, message', [
    (['view', str(CONFIG)], 'give --domain N'),
    (['run', str(CONFIG), '--view', '70000'], 'the port must be in 1..65535'),
    (['view', str(CONFIG), '--domain', '3', '--controller', 'plant'], "is the name of one of uaman's nodes"),
    (['view', str(CONFIG), '--domain', '3', '--controller', '9lives'], 'is not a ROS 2 node name'),
])
def test_view_arguments_that_cannot_work_are_refused(argv, message, capsys, tmp_path):
    """View arguments that cannot work are refused."""
    from uaman_tools.cli import main
    assert main(argv + (['--out', str(tmp_path / 'r')] if argv[0] == 'run' else [])) == 2
    assert message in capsys.readouterr().err


# -- a run seen and tuned by the real client ------------------------------------------------

SETS = ['/controller.eta=2.0', '/controller.eta=-1', '/plant.dt=0.002', '/controller.gama=1',
        '/controller.dt=0.01']


@pytest.fixture(scope='module')
def served(tmp_path_factory):
    """One lockstep run with --view, and three clients: a tuner, a malformed one, one that never reads."""
    why = _client_missing()
    if why:
        pytest.skip(why)
    from conftest import _DOMAINS
    from support.ws_raw import connect_and_stall
    tmp = tmp_path_factory.mktemp('view')
    port = _free_port()
    out = tmp / 'run'
    run = subprocess.Popen([sys.executable, '-m', 'uaman_tools.cli', 'run', str(CONFIG), '--duration', '6',
                            '--view', str(port), '--out', str(out), '--domain', str(next(_DOMAINS))],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    domain = run.args[run.args.index('--domain') + 1]
    # a second view of the same run, joining its domain as `uaman view CONFIG --domain N`
    port2 = _free_port()
    viewer = subprocess.Popen([sys.executable, '-m', 'uaman_tools.cli', 'view', str(CONFIG),
                               '--domain', domain, '--port', str(port2)], cwd=ROOT)
    url = f'ws://127.0.0.1:{port}'
    node = [shutil.which('node'), str(CLIENT / 'client.js'), url]
    watcher = subprocess.Popen([node[0], node[1], f'ws://127.0.0.1:{port2}', str(tmp / 'domain.json'),
                                '--seconds', '400'])
    tuner = subprocess.Popen(node + [str(tmp / 'tuner.json'), '--seconds', '400']
                             + [a for s in SETS for a in ('--set', s)])
    bad = subprocess.Popen(node + [str(tmp / 'bad.json'), '--seconds', '400', '--malformed'])
    stalled = connect_and_stall('127.0.0.1', port, channels=len(CHANNELS))
    try:
        printed, _ = run.communicate(timeout=600)
        tuner.wait(timeout=60)
        bad.wait(timeout=60)
        viewer.send_signal(signal.SIGINT)
        viewer.wait(timeout=30)
        watcher.wait(timeout=30)
    finally:
        stalled.close()
        for p in (run, tuner, bad, viewer, watcher):
            if p.poll() is None:
                p.kill()
    from uaman_bags import read_bag
    return {'code': run.returncode, 'printed': printed, 'out': out, 'rec': read_bag(out / 'bag'),
            'tuner': json.loads((tmp / 'tuner.json').read_text()),
            'bad': json.loads((tmp / 'bad.json').read_text()), 'view_log': (out / 'view.log').read_text(),
            'domain': json.loads((tmp / 'domain.json').read_text()), 'viewer_code': viewer.returncode}


@pytest.mark.nodes
def test_the_run_is_unharmed_by_its_clients(served):
    """The run is unharmed by its clients."""
    assert served['code'] == 0, served['printed']
    assert 'run ok' in served['printed']
    rec = served['rec']
    assert rec.counts['/state'] == 6001  # every state recorded: the view held nothing up


@pytest.mark.nodes
def test_the_client_sees_every_channel_with_its_schema(served):
    """The client sees every channel with its schema."""
    got = served['tuner']
    assert got['connected'] and got['protocol'] == 'foxglove.sdk.v1'
    assert 'parameters' in got['serverInfo']['capabilities']
    chans = {c['topic']: c for c in got['channels']}
    assert set(chans) == set(CHANNELS)
    scene = chans['/uaman/scene']
    assert (scene['schemaName'], scene['encoding']) == ('foxglove.SceneUpdate', 'protobuf')
    assert chans['/uaman/tf']['schemaName'] == 'foxglove.FrameTransforms'
    for topic, schema in SCHEMAS.items():
        assert chans[topic]['encoding'] == 'json' and chans[topic]['schemaEncoding'] == 'jsonschema'
        assert json.loads(chans[topic]['schema']) == schema
    assert got['counts']['/uaman/scene'] > 0 and got['counts']['/uaman/tf'] > 0


@pytest.mark.nodes
def test_the_messages_are_the_runs_own_samples(served):
    """The messages are the runs own samples."""
    rec, got = served['rec'], served['tuner']
    st, sw = rec.streams['state'], rec.streams['switch_torque']
    first: dict[int, int] = {}
    for i, s in enumerate(st.stamp_ns.tolist()):
        first.setdefault(int(s), i)
    ref = {int(s): row for s, row in zip(rec.streams['reference'].stamp_ns.tolist(),
                                         rec.streams['reference'].values.tolist())}
    states = got['messages']['/uaman/state']
    assert len(states) > 100  # 100 Hz of a 6 s run, from when the client subscribed
    for m in states:
        t = int(m['logTime'])
        assert t in first and math.isclose(m['data']['t'], t * 1e-9, rel_tol=0, abs_tol=1e-12)
        row = st.values[first[t]]
        assert m['data']['q'] == list(row[:2]) and m['data']['dq'] == list(row[2:4])
    for m in got['messages']['/uaman/reference']:
        assert m['data']['q_r'] == ref[int(m['logTime'])][:2]
    for m in got['messages']['/uaman/error']:
        t = int(m['logTime'])
        assert m['data']['e'] == [st.values[first[t]][j] - ref[t][j] for j in range(2)]
    paired = 0
    for m in got['messages']['/uaman/torque']:
        i = first[int(m['logTime'])]
        assert m['data']['u'] == st.values[i][4 + 1]  # the Acrobot's actuated joint 2
        if m['data']['switching'] is not None:
            assert m['data']['switching'] == sw.values[i]  # the controller's answer to this state
            paired += 1
    # the rest came to the view before their state did (two writers, no common order): null, not guessed
    assert paired > 0.5 * len(got['messages']['/uaman/torque'])
    names = {d['data']['name'] for d in got['messages']['/uaman/diagnostics']}
    assert names >= {'uaman/plant', 'uaman/controller'}


@pytest.mark.nodes
def test_eta_set_from_the_client_is_taken_and_recorded(served):
    """Eta set from the client is taken and recorded."""
    rec, got = served['rec'], served['tuner']
    answers = {p['id']: {q['name']: q.get('value') for q in p['parameters']} for p in got['parameterValues']}
    assert answers['get-all']['/controller.eta'] == 1.0 and '/controller.law' in answers['get-all']
    assert answers['set0'] == {'/controller.eta': 2.0}
    events = [e for e in rec.parameter_events if e['node'].lstrip('/') == 'controller' and e['name'] == 'eta']
    assert [e['value'] for e in events] == [2.0]
    assert 'eta=2.0' in rec.diagnostics['uaman/controller']['values']['law_changes']


@pytest.mark.nodes
def test_a_refused_value_comes_back_with_the_controllers_reason_and_the_old_value_stays(served):
    """A refused value comes back with the controllers reason and the old value stays."""
    got = served['tuner']
    answers = {p['id']: {q['name']: q.get('value') for q in p['parameters']} for p in got['parameterValues']}
    errors = [s['message'] for s in got['statuses'] if s['level'] == 2 and s.get('id') == 'uaman-parameters']
    assert any(m.startswith('/controller.eta = -1.0 refused by /controller:') and 'out of range' in m
               for m in errors), errors
    assert answers['set1'] == {'/controller.eta': 2.0}


@pytest.mark.nodes
@pytest.mark.parametrize('index, reason', [
    (2, '/plant.dt: only /controller parameters can be set from the view'),
    (3, "/controller.gama: /controller has no run-time parameter 'gama' (did you mean 'gamma'?)"),
    (4, '/controller.dt: read-only at run time'),
])
def test_a_set_of_another_nodes_or_an_unknown_parameter_is_refused_with_the_reason(served, index, reason):
    """A set of another nodes or an unknown parameter is refused with the reason."""
    got = served['tuner']
    errors = [s['message'] for s in got['statuses'] if s.get('id') == 'uaman-parameters']
    assert any(m.startswith(reason) for m in errors), errors
    answer = next(p for p in got['parameterValues'] if p['id'] == f'set{index}')
    assert all(q.get('value') is None for q in answer['parameters'])  # nothing set, nothing published
    name = SETS[index].split('=')[0].split('.')
    changed = [e for e in served['rec'].parameter_events
               if e['node'] == name[0] and e['name'] == name[1]]
    assert not changed  # no node changed it


@pytest.mark.nodes
def test_malformed_protocol_messages_get_an_error_status_and_the_client_is_served_on(served):
    """Malformed protocol messages get an error status and the client is served on."""
    bad = served['bad']
    assert bad['malformedSent'] == 4
    invalid = [s for s in bad['statuses'] if s['level'] == 2 and s['message'].startswith('Invalid message')]
    assert len(invalid) == 4, bad['statuses']
    assert bad['counts']['/uaman/state'] > 100 and bad['closed'] == 'server closed'


@pytest.mark.nodes
def test_a_client_that_never_reads_holds_up_neither_the_loop_nor_the_view(served):
    """A client that never reads holds up neither the loop nor the view."""
    log = served['view_log']
    counts = dict(kv.rsplit(' ', 1) for kv in log.strip().splitlines()[-1].split(']: ', 1)[1].split('; '))
    frames, states = int(counts['frames']), int(counts['states'])
    # every due state the view took became a frame: states come at 1 kHz of simulated time, frames at
    # 100 Hz, so at most 10 states lie between two frames (best effort: the states a loaded machine
    # drops never reach the view; a CI run's view took 424 frames' worth, not the 600 of the run)
    assert states > 0 and frames >= states // 10
    assert int(counts['dropped_before_logging']) == 0  # logging never waited for that client
    assert int(counts['logged']) >= frames


def test_the_server_drops_for_a_client_that_never_reads_and_the_logging_goes_on():
    """The server drops for a client that never reads and the logging goes on."""
    foxglove = pytest.importorskip('foxglove')
    from support.ws_raw import connect_and_stall
    ctx = foxglove.Context()
    channel = foxglove.Channel('/flood', schema={'type': 'object'}, context=ctx)
    port = _free_port()
    server = start_server(host='127.0.0.1', port=port, context=ctx, backlog=16, parameters=False)
    stalled = connect_and_stall('127.0.0.1', port, channels=1)
    payload = {'data': 'x' * 1000}
    sent = 50_000  # 50 MB: far more than the kernel's buffers and the server's 16 messages
    try:
        time.sleep(0.5)  # the subscription is in
        logger = threading.Thread(target=lambda: [channel.log(payload, log_time=i) for i in range(sent)])
        logger.start()
        logger.join(timeout=120.0)
        assert not logger.is_alive(), 'log() waited for a client that does not read'
        stalled.settimeout(2.0)
        received = 0
        try:
            while True:
                chunk = stalled.recv(1 << 20)
                if not chunk:
                    break
                received += len(chunk)
        except OSError:  # timed out: nothing more queued for it (or dropped by the server)
            pass
        assert received < sent * 1000 / 5, f'{received} bytes of {sent * 1000} reached the stalled client'
    finally:
        stalled.close()
        server.stop()


@pytest.mark.nodes
def test_uaman_view_joins_a_running_domain_and_serves_the_same_samples(served):
    """Uaman view joins a running domain and serves the same samples."""
    rec, got = served['rec'], served['domain']
    assert served['viewer_code'] == 0 and got['closed'] == 'server closed'
    st = rec.streams['state']
    first = {}
    for i, s in enumerate(st.stamp_ns.tolist()):
        first.setdefault(int(s), i)
    states = got['messages']['/uaman/state']
    assert len(states) > 100
    for m in states:
        row = st.values[first[int(m['logTime'])]]
        assert m['data']['q'] + m['data']['dq'] == list(row[:4])


# -- a bag played to the same view ----------------------------------------------------------

@pytest.mark.nodes
def test_a_bag_plays_to_the_same_channels_with_its_timeline(served, tmp_path):
    """A bag plays to the same channels with its timeline."""
    from uaman_tools.view_bag import frames_of
    rec = served['rec']
    frames = frames_of(rec, model='acrobot')
    assert [f.t_ns for f in frames if f.plot] == [k * 10_000_000 for k in range(601)]
    live = {int(m['logTime']): m['data'] for m in served['tuner']['messages']['/uaman/torque']}
    for f in frames:
        if f.t_ns in live and live[f.t_ns]['switching'] is not None:
            assert (f.u, f.switching) == (live[f.t_ns]['u'], live[f.t_ns]['switching'])
    port = _free_port()
    play = subprocess.Popen([sys.executable, '-m', 'uaman_tools.cli', 'view', str(served['out'] / 'bag'),
                             '--port', str(port), '--speed', '4', '--once'], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    client = subprocess.run([shutil.which('node'), str(CLIENT / 'client.js'), f'ws://127.0.0.1:{port}',
                             str(tmp_path / 'bag.json'), '--seconds', '120'], timeout=180)
    _, err = play.communicate(timeout=60)
    assert play.returncode == 0 and client.returncode == 0, err
    got = json.loads((tmp_path / 'bag.json').read_text())
    assert {'time', 'playbackControl'} <= set(got['serverInfo']['capabilities'])
    assert {c['topic'] for c in got['channels']} == set(CHANNELS)
    bag_states = {f.t_ns: f.x for f in frames if f.plot}
    assert len(got['messages']['/uaman/state']) > 300
    for m in got['messages']['/uaman/state']:
        assert m['data']['q'] + m['data']['dq'] == list(bag_states[int(m['logTime'])])


def test_the_player_seeks_pauses_and_ends():
    """The player seeks pauses and ends."""
    from uaman_tools.view_bag import Player
    frames = [Frame(t_ns=k * 10_000_000, x=(0.0,) * 4, r=None, u=0.0, switching=None, scene=False, plot=True)
              for k in range(101)]
    sent, times = [], []
    p = Player(frames, log=lambda f: sent.append(f.t_ns), broadcast=times.append, speed=2.0)
    p.advance(0.25)  # 0.5 s of the bag
    assert sent == [k * 10_000_000 for k in range(51)] and times[-1] == 500_000_000
    p.seek(200_000_000)
    sent.clear()
    p.advance(0.0)
    assert sent == [200_000_000] and p.seeks == 1
    p.playing = False
    p.advance(10.0)
    assert p.now == 200_000_000
    p.playing = True
    p.advance(10.0)
    assert p.ended and sent[-1] == 1_000_000_000
    with pytest.raises(ValueError, match='--speed'):
        Player(frames, log=print, broadcast=print, speed=0.0)


def test_uaman_view_of_a_missing_bag_is_one_line(tmp_path, capsys):
    """Uaman view of a missing bag is one line."""
    from uaman_tools.cli import main
    missing = tmp_path / 'nope.mcap'
    assert main(['view', str(missing)]) == 2
    err = capsys.readouterr().err
    assert 'no such bag' in err and len(err.strip().splitlines()) == 1


def test_the_layout_names_the_views_channels():
    """The layout names the views channels."""
    layout = json.loads((ROOT / 'docs' / 'foxglove-layout.json').read_text())
    text = json.dumps(layout)
    for topic in ('/uaman/scene', '/uaman/error', '/uaman/torque'):
        assert topic in text
    kinds = {k.split('!')[0] for k in layout['configById']}
    assert {'3D', 'Plot'} <= kinds


def test_the_launch_argument_view_adds_the_view_node_with_its_port(tmp_path):
    """The launch argument view adds the view node with its port."""
    import yaml
    from uaman_tools.launch_plan import launch_plan, stop_chain
    port = _free_port()
    specs, out = launch_plan(config=CONFIG, view=port, out=str(tmp_path / 'l'))
    assert specs[0].name == 'view' and specs[0].executable == 'view'
    params = yaml.safe_load(Path(specs[0].parameters[0]).read_text())['view']['ros__parameters']
    assert params['port'] == port and params['model'] == 'acrobot' and params['dt'] == 0.001
    assert params['controller_name'] == 'controller'
    specs, _ = launch_plan(config=CONFIG, view=port, out=str(tmp_path / 'e'), controller='my_controller')
    params = yaml.safe_load(Path(specs[0].parameters[0]).read_text())['view']['ros__parameters']
    assert params['controller_name'] == 'my_controller'  # an external controller's parameters are served
    chain = dict(stop_chain([s.name for s in specs]))
    assert chain['view'] == 'recorder' and chain['trajectory'] == 'view'  # stopped after the loop
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        with pytest.raises(ValueError, match='is in use'):
            launch_plan(config=CONFIG, view=busy.getsockname()[1], out=str(tmp_path / 'm'))


def test_a_view_that_ends_during_a_run_is_said_once_and_the_run_goes_on(tmp_path):
    """A view that ends during a run is said once and the run goes on."""
    from uaman_tools.runner import _view_ended
    from uaman_tools.verdict import RunReport
    (tmp_path / 'view.log').write_text('[INFO] serving\nerror: cannot serve the view on 127.0.0.1:8765: '
                                       'the port is in use\n')
    proc = subprocess.Popen([sys.executable, '-c', 'raise SystemExit(2)'])
    proc.wait()
    procs = {'plant': None, 'view': proc}
    logs = {'view': open(tmp_path / 'log', 'w')}
    report = RunReport(ok=False, out=tmp_path, mode='realtime')
    said = []
    _view_ended(procs, logs, report, tmp_path, said.append)
    assert list(procs) == ['plant'] and not logs and not report.failed  # not a failure of the run
    assert said == report.messages and len(said) == 1
    assert said[0].startswith('the view ended during the run (exit code 2); the run goes on without it: '
                              'error: cannot serve the view')
