"""Bags: writing and reading them, repair, `uaman analyze`, and recorded runs of the nodes."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from uaman_bags.analyze import analyze_bag, answered
from uaman_bags import (CONFIG_TOPIC, ROS_DISTRO, STRAYS_KEY, BagError, BagWriter, qos, read_bag,
                        repair, typestore)
from uaman_tools.cli import main as uaman
from uaman_config.config import load_config
from uaman_sim.metrics import metrics
from uaman_studies.simulate import simulate

from support.tuning import run_with_a_change

CONFIG = Path(__file__).resolve().parents[1] / 'config'
T0 = 1_700_000_000_000_000_000  # log times: ns since the epoch
METRIC_KEYS = ('samples', 'duration_s', 'max_abs_error', 'max_abs_error_after_0_5s', 'rms_error',
               'settling_time_0_01', 'settling_time_0_05', 'diverged', 'divergence_time',
               'divergence_reason', 'peak_torque', 'rms_torque', 'switches_per_second')


# -- synthetic bags of offline runs (no ROS needed) -------------------------------

def _msgs():
    ts = typestore()
    t = ts.types
    return (ts, t['sensor_msgs/msg/JointState'], t['std_msgs/msg/Header'], t['builtin_interfaces/msg/Time'],
            t['std_msgs/msg/Float64'], t['std_msgs/msg/String'])


def _joint_state(k_ns, position, velocity, effort):
    ts, js, header, stamp, _, _ = _msgs()
    sec, nsec = divmod(int(k_ns), 1_000_000_000)
    msg = js(header=header(stamp=stamp(sec=sec, nanosec=nsec), frame_id=''), name=['q1', 'q2'],
             position=np.array(position, dtype=float), velocity=np.array(velocity, dtype=float),
             effort=np.array(effort, dtype=float))
    return ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState')


def config_doc(cfg):
    """Return the configuration document the recorder writes for ``cfg``."""
    return {'uaman_version': '0.1.0', 'source': cfg.source, 'run': cfg.run,
            'nodes': {'plant': cfg.plant, 'trajectory': cfg.trajectory, 'controller': cfg.controller},
            'missing_nodes': [], 'topics': {'state': '/state', 'reference': '/reference', 'torque': '/torque',
                                            'switch_torque': '/switch_torque'}}


def write_offline_bag(path, cfg, tr, *, storage='mcap', resend_first=True, with_config=True,
                      with_switch=True, extra=0, strays=()):
    """Write the bag the recorder would write of a lockstep run equal to the trace ``tr``.

    ``extra``: samples recorded past the trace's end, as a node run keeps going; ``strays``:
    ranges (k0, k1) of steps during which a stray also published states, one step ahead and
    0.3 rad off, marked as the recorder marks them (uaman.strays), the owner's torques still there.
    """
    ts, _, _, _, f64, string = _msgs()
    w = BagWriter(path, storage=storage)
    for name, typ in (('/state', 'sensor_msgs/msg/JointState'), ('/reference', 'sensor_msgs/msg/JointState'),
                      ('/torque', 'std_msgs/msg/Float64'), ('/switch_torque', 'std_msgs/msg/Float64')):
        if name != '/switch_torque' or with_switch:
            w.add_topic(name, typ, offered_qos=[qos(depth=0, keep_all=True)])
    t = T0
    if with_config:
        w.add_topic(CONFIG_TOPIC, 'std_msgs/msg/String', offered_qos=[qos(depth=1, transient_local=True)])
        doc = string(data=json.dumps(config_doc(cfg)))
        w.write(CONFIG_TOPIC, t, ts.serialize_cdr(doc, 'std_msgs/msg/String'))
    dt_ns = int(round(cfg.plant['dt'] * 1e9))
    j = cfg.model().actuated
    n = len(tr.t) + extra
    spans: dict[int, list[int]] = {}
    x = np.vstack([tr.x, np.repeat(tr.x[-1:], extra, axis=0)])
    r = np.vstack([tr.r, np.repeat(tr.r[-1:], extra + 10, axis=0)])
    u = np.concatenate([tr.u[:-1], np.full(extra + 1, 0.5)])
    for k in range(len(r)):  # the reference streamed ahead
        w.write('/reference', t, _joint_state(k * dt_ns, r[k, :2], r[k, 2:4], r[k, 4:6]))
    for k in range(n):
        effort = [0.0, 0.0]
        if k:
            effort[j] = u[k - 1]
        t += 300_000
        state = _joint_state(k * dt_ns, x[k, :2], x[k, 2:], effort)
        w.write('/state', t, state)
        if k == 0 and resend_first:
            w.write('/state', t + 1, state)  # the plant sent state 0 again
        for k0, k1 in strays:
            if k0 <= k <= k1:
                spans.setdefault(k0, [t, 0])
                spans[k0][1] = t + 2
                w.write('/state', t + 2, _joint_state((k + 1) * dt_ns, x[k, :2] + 0.3, x[k, 2:], effort))
        t += 200_000
        w.write('/torque', t, ts.serialize_cdr(f64(data=float(u[k])), 'std_msgs/msg/Float64'))
        if with_switch:
            sw = tr.switch[k] if k < len(tr.t) - 1 else 0.0
            w.write('/switch_torque', t + 1, ts.serialize_cdr(f64(data=float(sw)), 'std_msgs/msg/Float64'))
    if spans:
        w.set_custom_data(STRAYS_KEY, json.dumps({'state': [spans[k0] for k0 in sorted(spans)]}))
    w.close()
    return path


def assert_same_metrics(bag_metrics, offline, *, tol=1e-12):
    """Assert the bag's metrics equal the offline ones (floats to ``tol``)."""
    for key in METRIC_KEYS:
        a, b = bag_metrics[key], offline[key]
        if isinstance(b, float) and a is not None:
            assert a == pytest.approx(b, rel=tol, abs=tol), key
        elif isinstance(b, list):
            assert a == pytest.approx(b, rel=tol, abs=tol) if None not in b else a == b, key
        else:
            assert a == b, key


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_writer_writes_rosbag2_metadata(tmp_path, storage):
    """Writer writes rosbag2 metadata."""
    ts, _, _, _, f64, _ = _msgs()
    w = BagWriter(tmp_path / 'b', storage=storage)
    w.add_topic('/torque', 'std_msgs/msg/Float64', offered_qos=[qos(depth=100)])
    for i in range(10):
        w.write('/torque', T0 + i, ts.serialize_cdr(f64(data=float(i)), 'std_msgs/msg/Float64'))
    w.set_custom_data('uaman.version', '0.1.0')
    w.close()
    meta = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['ros_distro'] == ROS_DISTRO
    assert meta['storage_identifier'] == storage and meta['custom_data'] == {'uaman.version': '0.1.0'}
    (topic,) = meta['topics_with_message_count']
    assert topic['message_count'] == 10
    assert topic['topic_metadata']['type_description_hash'] == typestore().hash_rihs01('std_msgs/msg/Float64')
    qos_dict = topic['topic_metadata']['offered_qos_profiles'][0]
    assert qos_dict['reliability'] == 'reliable' and qos_dict['history'] == 'keep_last'
    if storage == 'mcap':
        pytest.importorskip('mcap')
        from mcap.reader import make_reader
        with open(tmp_path / 'b' / 'b.mcap', 'rb') as f:
            reader = make_reader(f)
            (channel,) = reader.get_summary().channels.values()
            assert channel.metadata['topic_type_hash'] == topic['topic_metadata']['type_description_hash']
            assert 'offered_qos_profiles' in channel.metadata
            (record,) = list(reader.iter_metadata())
            assert f'ros_distro: {ROS_DISTRO}' in record.metadata['serialized_metadata']
    else:
        import sqlite3
        con = sqlite3.connect(tmp_path / 'b' / 'b.db3')
        assert con.execute('SELECT ros_distro FROM schema').fetchone()[0] == ROS_DISTRO
        con.close()
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'b', storage=storage)


@pytest.mark.parametrize('config,duration,storage', [
    ('planar.yaml', 1.5, 'mcap'), ('acrobot.yaml', 0.3, 'sqlite3')], ids=['planar-mcap', 'acrobot-diverges'])
def test_analysis_of_a_bag_equals_the_offline_metrics(tmp_path, config, duration, storage):
    """Analysis of a bag equals the offline metrics."""
    cfg = load_config(CONFIG / config)
    tr = simulate(cfg, duration=duration)
    extra = 200 if tr.diverged else 0  # a node run goes on after the divergence, offline stops
    bag = write_offline_bag(tmp_path / 'bag', cfg, tr, storage=storage, extra=extra)
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet']) == 0
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert_same_metrics(got, metrics(tr))
    assert got['diverged'] == (config == 'acrobot.yaml')  # the acrobot's paper law diverges at 0.066 s
    assert got['timing']['repeated_states'] == 1 and got['timing']['missing_samples'] == 0
    assert got['bag']['samples'] == len(tr.t) + extra and got['bag']['storage'] == storage
    assert got['parameters']['controller'] == cfg.controller
    for name in ('positions', 'errors', 'torque', 'timing'):
        assert (tmp_path / 'an' / f'{name}.png').stat().st_size > 1000


def test_several_bags_are_overlaid_in_one_table(tmp_path, capsys):
    """Several bags are overlaid in one table."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    configs = {'a': cfg, 'b': cfg.with_overrides('controller', eta=50.0)}
    traces = {name: simulate(c, duration=0.5) for name, c in configs.items()}
    bags = [write_offline_bag(tmp_path / name / 'bag', configs[name], tr, extra=100)
            for name, tr in traces.items()]
    assert uaman(['analyze', *map(str, bags), '--out', str(tmp_path / 'an')]) == 0
    runs = json.loads((tmp_path / 'an' / 'metrics.json').read_text())['runs']
    assert [r['label'] for r in runs] == ['a (eta=1.0)', 'b (eta=50.0)']
    for r, tr in zip(runs, traces.values()):
        assert_same_metrics(r, metrics(tr))
    assert runs[0]['divergence_time'] < runs[1]['divergence_time']
    out = capsys.readouterr()
    assert 'a (eta=1.0)' in out.out and 'b (eta=50.0)' in out.out and '[2/2]' in out.err


def test_a_bag_whose_every_state_a_stray_shared_says_so(tmp_path):
    """Issue 24, item 11: all states in a stray's span: said as that, not "the bag holds no state message"."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    tr = simulate(cfg, duration=0.05)
    bag = write_offline_bag(tmp_path / 'all', cfg, tr, strays=[(0, tr.t.size + 5)])
    with pytest.raises(BagError, match=r"every one of the bag's \d+ state messages was taken while another "
                       'endpoint published'):
        analyze_bag(bag)


def test_states_and_torques_pair_by_step_after_left_out_spans(tmp_path):
    """States and torques pair by step after left out spans."""
    # the i-th torque was paired with the i-th kept state: after a stray's span the latency came out
    # negative and the switching series shifted; now each torque goes with the state it answered
    cfg = load_config(CONFIG / 'acrobot.yaml')  # the paper's law: diverges at 0.066 s
    tr = simulate(cfg, duration=0.3)
    clean = analyze_bag(write_offline_bag(tmp_path / 'clean', cfg, tr, extra=200))
    holed = analyze_bag(write_offline_bag(tmp_path / 'holed', cfg, tr, extra=200,
                                          strays=[(20, 30), (45, 50)]))
    assert holed.metrics['stray_messages'] == {'state': 2 * (11 + 6)}  # the owner's and the stray's
    assert holed.metrics['timing']['missing_samples'] == 11 + 6
    assert clean.latency_ms.size == holed.latency_ms.size + 17
    assert holed.latency_ms.min() >= 0.0
    assert holed.latency_ms == pytest.approx(0.2, abs=1e-5)  # every torque 0.2 ms after its state
    assert holed.metrics['diverged'] and holed.metrics['divergence_time'] == clean.metrics['divergence_time']
    kept = np.isin(clean.trace.t, holed.trace.t)
    assert kept.sum() == holed.trace.t.size
    np.testing.assert_array_equal(holed.trace.switch[:-1], clean.trace.switch[kept][:-1])
    assert np.isnan(holed.trace.switch[-1])


def test_a_burst_of_late_torques_pairs_one_each_with_the_states_before_it():
    """A burst of late torques pairs one each with the states before it."""
    # real time: states every 1 ms (ms 0..9), torques 0.3 ms after theirs, but those of states 3, 4
    # and 5 all at 5.5 ms (the controller stalled), and state 7 refused (no torque)
    state_ns = np.arange(10) * 1_000_000
    steps = [0, 1, 2, 3, 4, 5, 6, 8, 9]
    torque_ns = np.array([5_500_000 if k in (3, 4, 5) else k * 1_000_000 + 300_000 for k in steps])
    assert answered(state_ns, torque_ns).tolist() == steps
    assert answered(state_ns[5:], torque_ns).tolist() == [-1] * 5 + [0, 1, 3, 4]  # none before its state


def test_a_run_that_ended_early_is_said_to(tmp_path, capsys):
    """A run that ended early is said to."""
    # a run killed at 0.17 s of 20 s was analysed without a word
    cfg = load_config(CONFIG / 'planar.yaml').with_overrides('run', duration=20.0)
    bag = write_offline_bag(tmp_path / 'bag', cfg, simulate(cfg, duration=0.17))
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet']) == 0
    assert 'the run ended early: its last state is at t = 0.170 s of its 20 s' in capsys.readouterr().out
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert got['timing']['ended_early'] == {'t_s': pytest.approx(0.17), 'duration_s': 20.0}
    whole = cfg.with_overrides('run', duration=0.17)
    bag = write_offline_bag(tmp_path / 'whole', whole, simulate(whole, duration=0.17))
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an2'), '--quiet']) == 0
    assert 'ended early' not in capsys.readouterr().out


def test_without_switch_topic_switches_are_none(tmp_path):
    """Without switch topic switches are none."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    bag = write_offline_bag(tmp_path / 'bag', cfg, simulate(cfg, duration=0.5), with_switch=False)
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet']) == 0
    assert json.loads((tmp_path / 'an' / 'metrics.json').read_text())['switches_per_second'] is None


def _unrelated(tmp_path):
    ts, _, _, _, _, string = _msgs()
    w = BagWriter(tmp_path / 'chatter')
    w.add_topic('/chatter', 'std_msgs/msg/String')
    w.write('/chatter', T0, ts.serialize_cdr(string(data='hello'), 'std_msgs/msg/String'))
    w.close()
    return tmp_path / 'chatter'


def _empty(tmp_path):
    w = BagWriter(tmp_path / 'empty')
    w.add_topic('/state', 'sensor_msgs/msg/JointState')
    w.close()
    return tmp_path / 'empty'


def _no_config(tmp_path):
    cfg = load_config(CONFIG / 'acrobot.yaml')
    return write_offline_bag(tmp_path / 'bag', cfg, simulate(cfg, duration=0.2), with_config=False)


def _unclosed(tmp_path):
    (tmp_path / 'killed').mkdir()
    (tmp_path / 'killed' / 'killed.mcap').write_bytes(b'\x89MCAP0\r\n')
    return tmp_path / 'killed'


@pytest.mark.parametrize('make,message', [
    (lambda p: p / 'nowhere', 'no such bag'),
    (lambda p: p, 'not a rosbag2 bag'),
    (lambda p: (p / 'notes.txt').write_text('x') and p / 'notes.txt', 'not a bag'),
    (_empty, 'the bag is empty'),
    (_unrelated, "not a uaman run: no /state topic"),
    (_no_config, 'holds no parameters of plant, trajectory, controller'),
    (_unclosed, 'the bag was not closed'),
], ids=['missing', 'directory', 'file', 'empty', 'unrelated', 'no-config', 'unclosed'])
def test_analyze_refuses_what_is_not_a_run(tmp_path, capsys, make, message):
    """Analyze refuses what is not a run."""
    path = make(tmp_path)
    assert uaman(['analyze', str(path), '--out', str(tmp_path / 'an'), '--quiet']) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('uaman analyze: error: ') and message in err and len(err.splitlines()) == 1


def test_a_bag_without_config_is_analysed_with_the_config_file(tmp_path):
    """A bag without config is analysed with the config file."""
    path = _no_config(tmp_path)
    assert uaman(['analyze', str(path), '--config', str(CONFIG / 'acrobot.yaml'), '--out',
                  str(tmp_path / 'an'), '--quiet']) == 0


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_repair_rewrites_what_an_unclosed_bag_holds(tmp_path, storage):
    """What a SIGKILL leaves: the flushed part of the file, no summary, no metadata.yaml."""
    ts, _, _, _, f64, _ = _msgs()
    w = BagWriter(tmp_path / 'b', storage=storage, flush_period=0.0)
    w.add_topic('/torque', 'std_msgs/msg/Float64', offered_qos=[qos(depth=100)])
    for i in range(1000):
        w.write('/torque', T0 + i, ts.serialize_cdr(f64(data=float(i)), 'std_msgs/msg/Float64'))
    w.flush()
    for i in range(1000, 1100):  # written after the last flush: lost
        w.write('/torque', T0 + i, ts.serialize_cdr(f64(data=float(i)), 'std_msgs/msg/Float64'))
    shutil.copytree(tmp_path / 'b', tmp_path / 'killed')  # the files as the killed process left them
    w.close()
    assert not (tmp_path / 'killed' / 'metadata.yaml').exists()
    for f in (tmp_path / 'killed').iterdir():
        f.rename(f.with_name(f.name.replace('b.', 'killed.')))
    with pytest.raises(BagError, match='was not closed'):
        read_bag(tmp_path / 'killed')
    new, counts = repair(tmp_path / 'killed')
    assert new == tmp_path / 'killed-repaired' and counts == {'/torque': 1000}
    from rosbags.rosbag2 import Reader
    with Reader(new) as r:
        values = [ts.deserialize_cdr(raw, 'std_msgs/msg/Float64').data for _, _, raw in r.messages()]
        assert values == [float(i) for i in range(1000)] and r.ros_distro == ROS_DISTRO


# -- recorded runs of the nodes ---------------------------------------------------

@pytest.fixture
def rclpy():
    """Return rclpy, or skip where it is not installed."""
    return pytest.importorskip('rclpy')


def _decoded_rosbags(bag: Path) -> dict:
    from rosbags.rosbag2 import Reader
    ts = typestore()
    out: dict = {}
    with Reader(bag) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, _plain(ts.deserialize_cdr(raw, conn.msgtype))))
    return out


def _decoded_mcap(bag: Path) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out: dict = {}
    (file,) = bag.glob('*.mcap')
    with open(file, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, _plain(msg)))
    return out


def _plain(msg):
    """Return a decoded message (rosbags or mcap_ros2) as comparable plain values."""
    if hasattr(msg, 'position'):
        s = msg.header.stamp
        arrays = (msg.position, msg.velocity, msg.effort)
        return (s.sec, s.nanosec, list(msg.name), *(list(map(float, a)) for a in arrays))
    if hasattr(msg, 'clock'):
        return (msg.clock.sec, msg.clock.nanosec)
    if hasattr(msg, 'changed_parameters'):
        return (msg.node, [p.name for p in msg.new_parameters], [p.name for p in msg.changed_parameters])
    if hasattr(msg, 'status'):
        return [(st.name, int(st.level), st.message, [(kv.key, kv.value) for kv in st.values])
                for st in msg.status]
    return msg.data


@pytest.mark.nodes
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_lockstep_run_is_recorded_completely(rclpy, domain, tmp_path, storage):
    """A lockstep run is recorded completely."""
    cfg = load_config(CONFIG / 'planar.yaml')
    duration = 1.5
    n = int(round(duration / cfg.plant['dt']))
    out = tmp_path / 'run'
    assert uaman(['run', str(CONFIG / 'planar.yaml'), '--duration', str(duration), '--out', str(out),
                  '--domain', str(domain), '--storage', storage]) == 0
    bag = out / 'bag'
    run = json.loads((out / 'run.json').read_text())
    plant = run['plant']
    assert plant['states_published'] == n + 1 + plant['resent_states']
    lookahead = 500
    expect = {'/state': plant['states_published'], '/clock': n + 1, '/torque': n + 1, '/switch_torque': n + 1,
              '/reference': n + 1 + lookahead, CONFIG_TOPIC: 1}
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert {t: counts.get(t) for t in expect} == expect
    assert run['recorder']['counts'] == counts
    assert meta['ros_distro'] == ROS_DISTRO and meta['storage_identifier'] == storage
    config = json.loads(meta['custom_data']['uaman.config'])
    assert config['nodes']['controller']['law'] == 'paper' and config['uaman_version']
    assert config['recorder']['storage'] == storage and config['recorder']['bag'] == str(bag)
    # every sample time, once (a resent state 0 repeats its stamp)
    rec = read_bag(bag)
    for topic, count in (('state', n + 1), ('reference', n + 1 + lookahead)):
        stamps = np.unique(rec.streams[topic].stamp_ns)
        np.testing.assert_array_equal(stamps, np.arange(count) * 1_000_000)
    # the same messages through rosbags and through the mcap libraries
    via_rosbags = _decoded_rosbags(bag)
    assert {t: len(v) for t, v in via_rosbags.items()} == counts
    if storage == 'mcap':
        pytest.importorskip('mcap_ros2')
        assert _decoded_mcap(bag) == via_rosbags
    # the analysis of the bag gives the offline numbers
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet']) == 0
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert_same_metrics(got, metrics(simulate(cfg, duration=duration)))
    assert got['switches_per_second'] is not None and got['timing']['missing_samples'] == 0
    assert got['timing']['state_to_torque_latency_ms']['p50'] > 0


def test_a_bag_of_three_topics_is_analysed_with_the_config_file(tmp_path, capsys):
    """A bag of three topics is analysed with the config file."""
    # what `ros2 bag record /state /reference /torque` makes of a run: no configuration
    cfg = load_config(CONFIG / 'acrobot.yaml')
    path = write_offline_bag(tmp_path / 'bag', cfg, simulate(cfg, duration=0.2), with_config=False,
                             with_switch=False)
    assert sorted(read_bag(path).counts) == ['/reference', '/state', '/torque']
    assert uaman(['analyze', str(path), '--out', str(tmp_path / 'no'), '--quiet']) == 2
    assert 'give the config file with --config' in capsys.readouterr().err
    assert uaman(['analyze', str(path), '--config', str(CONFIG / 'acrobot.yaml'), '--out',
                  str(tmp_path / 'an'), '--quiet']) == 0
    assert json.loads((tmp_path / 'an' / 'metrics.json').read_text())['switches_per_second'] is None


@pytest.mark.nodes
def test_a_parameter_change_is_in_the_bag_and_the_analysis(rclpy, domain, tmp_path):
    """A parameter change is in the bag and the analysis."""
    cfg = load_config(CONFIG / 'planar.yaml')
    duration = 4.0
    rep = run_with_a_change(cfg=cfg, out=tmp_path / 'run', mode='lockstep', duration=duration, domain=domain,
                            name='eta', value=2.0, at=1.0)
    assert rep.ok, rep.messages
    bag = tmp_path / 'run' / 'bag'
    rec = read_bag(bag)
    (change,) = [e for e in rec.parameter_events if e['name'] == 'eta']
    assert change['node'] == '/controller' and change['value'] == 2.0
    assert uaman(['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet']) == 0
    got = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    (ch,) = got['parameter_changes']
    assert ch['name'] == 'eta' and ch['value'] == 2.0 and 1.0 <= ch['t'] < duration
    # the run follows the offline one up to the change and leaves it after
    from uaman_bags.analyze import config_of, trace_of
    tr, _, _ = trace_of(rec, config_of(rec))
    assert tr.events and tr.events[0][0] == ch['t']
    offline = simulate(cfg, duration=duration)
    before = tr.t < ch['t'] - 0.01
    assert np.abs(tr.x[before] - offline.x[:len(tr.t)][before]).max() <= 1e-12
    assert np.abs(tr.x[~before] - offline.x[:len(tr.t)][~before]).max() > 1e-9


def _recorder(tmp_path, domain, storage, **params):
    from uaman_tools.domains import node_env
    args = [sys.executable, '-m', 'uaman_ros.recorder_node', '--ros-args', '-p', f'bag:={tmp_path / "bag"}',
            '-p', f'storage:={storage}', '-p', "nodes:=''", '-p', f'stats_file:={tmp_path / "stats.json"}']
    for k, v in params.items():
        args += ['-p', f'{k}:={v}']
    return subprocess.Popen(args, env=node_env(domain), stdout=open(tmp_path / 'recorder.log', 'w'),
                            stderr=subprocess.STDOUT)


def _flood(rclpy, domain, n: int, proc, *, pause: float = 0.0):
    """Publish n states and n torques, ``pause`` s apart, once the recorder subscribes.

    The publisher holds what the recorder has not taken yet: keep it alive.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from uaman_ros.ros_common import QOS_STREAM, joint_state
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('flood', context=ctx)
    state = node.create_publisher(JointState, 'state', QOS_STREAM)
    torque = node.create_publisher(Float64, 'torque', QOS_STREAM)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    t0 = time.monotonic()
    while not (state.get_subscription_count() and torque.get_subscription_count()):
        ex.spin_once(timeout_sec=0.05)
        assert time.monotonic() - t0 < 30 and proc.poll() is None, 'the recorder did not subscribe'
    time.sleep(0.5)  # both ends matched
    for k in range(n):
        state.publish(joint_state(('q1', 'q2'), k * 1_000_000, [k, 0.0], [0.0, 0.0], [0.0, 0.0]))
        torque.publish(Float64(data=float(k)))
        time.sleep(pause)
    return ctx, node, ex


@pytest.mark.nodes
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigterm_closes_the_bag_with_everything_in_flight(rclpy, domain, tmp_path, storage):
    """The SIGTERM closes the bag with everything in flight."""
    proc = _recorder(tmp_path, domain, storage)
    n = 2000
    ctx, node, _ = _flood(rclpy, domain, n, proc, pause=0.0005)  # about a lockstep run's rate
    try:
        proc.send_signal(signal.SIGTERM)  # right after the last one: the recorder drains, then closes
        assert proc.wait(30) == 0
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / 'bag') as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts['/state'] == n and counts['/torque'] == n and counts[CONFIG_TOPIC] == 1
    assert json.loads((tmp_path / 'stats.json').read_text())['counts'] == counts


@pytest.mark.nodes
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigkill_leaves_what_was_flushed(rclpy, domain, tmp_path, storage, capsys):
    """The SIGKILL leaves what was flushed."""
    proc = _recorder(tmp_path, domain, storage, flush_period=0.2)
    n = 3000
    ctx, node, ex = _flood(rclpy, domain, n, proc)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:  # delivered and flushed (every 0.2 s)
            ex.spin_once(timeout_sec=0.05)
        proc.kill()
        proc.wait(10)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    bag = tmp_path / 'bag'
    assert not (bag / 'metadata.yaml').exists()
    (file,) = [f for f in bag.iterdir() if f.suffix in ('.mcap', '.db3')]
    from rosbags.rosbag2 import Reader
    with pytest.raises(FileNotFoundError):
        Reader(bag).open()  # rosbags wants metadata.yaml
    if storage == 'mcap':
        from rosbags.rosbag2.errors import ReaderError
        with pytest.raises(ReaderError, match='magic'):
            Reader(file).open()  # no footer
        pytest.importorskip('mcap')
        from mcap.exceptions import EndOfFile
        from mcap.records import Message
        from mcap.stream_reader import StreamReader
        seen = 0
        with open(file, 'rb') as f, pytest.raises(EndOfFile):  # every complete record, then the cut
            for record in StreamReader(f).records:
                seen += isinstance(record, Message)
        assert seen == 2 * n + 1
    else:
        with Reader(file) as r:  # the committed rows are a valid sqlite3 file
            assert r.message_count == 2 * n + 1
    assert uaman(['analyze', str(bag), '--quiet']) == 2
    assert 'uaman repair' in capsys.readouterr().err
    assert uaman(['repair', str(bag)]) == 0
    with Reader(tmp_path / 'bag-repaired') as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts == {CONFIG_TOPIC: 1, '/state': n, '/torque': n}


def test_recorder_refuses_an_existing_bag(tmp_path):
    """Recorder refuses an existing bag."""
    from uaman_tools.runner import run
    (tmp_path / 'bag').mkdir()
    with pytest.raises(ValueError, match='exists already'):
        run(load_config(CONFIG / 'planar.yaml'), out=tmp_path, duration=0.1, log=lambda *a: None)


@pytest.mark.nodes
def test_the_recorder_asks_again_for_parameters_whose_answer_was_lost(ros, tmp_path):
    """The recorder asks again for parameters whose answer was lost, and holds the values.

    rmw_fastrtps drops a response when the client's response reader has not
    matched within 100 ms (a busy machine): here the first request of each of
    the three kinds goes unanswered.
    """
    from rcl_interfaces.srv import (DescribeParameters, GetParameters, GetParameterTypes, ListParameters,
                                    SetParameters, SetParametersAtomically)
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from uaman_ros.recorder_node import RecorderNode
    ctx, ex = ros()
    arm = Node('arm', context=ctx, start_parameter_services=False)  # its services: answered by hand below
    services = [arm.create_service(kind, f'/arm/{name}', lambda req, res: res) for kind, name in (
        (ListParameters, 'list_parameters'), (GetParameterTypes, 'get_parameter_types'),
        (GetParameters, 'get_parameters'))]
    for kind, name in ((SetParameters, 'set_parameters'), (DescribeParameters, 'describe_parameters'),
                       (SetParametersAtomically, 'set_parameters_atomically')):  # the client waits for these
        arm.create_service(kind, f'/arm/{name}', lambda req, res: res)
    values = {'dt': 0.001, 'integrator': 'rk4'}
    from std_msgs.msg import Float64
    arm.create_publisher(Float64, 'torque', 10)  # the recorder takes state once a torque writer matched

    def answer(kind, req, res):
        if kind is ListParameters:
            res.result.names = sorted(values)
        elif kind is GetParameterTypes:
            res.types = [Parameter('x', value=values[n]).type_.value for n in req.names]
        else:
            res.values = [Parameter('x', value=values[n]).get_parameter_value() for n in req.names]
        return res

    rec = RecorderNode(context=ctx, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('nodes', value='arm')])
    ex.add_node(rec)
    taken = {s.srv_type: 0 for s in services}
    t0 = time.monotonic()
    while rec.config is None and time.monotonic() - t0 < 20:
        ex.spin_once(timeout_sec=0.01)
        for s in services:
            with s.handle:
                req, header = s.handle.service_take_request(s.srv_type.Request) or (None, None)
            if header is None:
                continue
            taken[s.srv_type] += 1
            if taken[s.srv_type] > 1:  # the first one is lost
                s.send_response(answer(s.srv_type, req, s.srv_type.Response()), header)
    try:
        assert rec.config is not None and rec.config['nodes'] == {'arm': values}
        assert rec.config['missing_nodes'] == []
        assert list(taken.values()) == [2, 2, 2] and rec._fetch[0].resent == 3
    finally:
        rec.close()
        rec.destroy_node()
        arm.destroy_node()


@pytest.mark.parametrize('declares', [False, True])
def test_the_recorder_believes_only_the_runs_node_of_a_name(ros, tmp_path, declares):
    """A node named controller that is not the run's (it lacks what the file gives the run's) is refused.

    Issue 24, item 1: an idle stray named ``controller`` answered the recorder first and the bag
    said law paper. With ``declares`` the node holds the file's values: it is believed.
    """
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from uaman_ros.recorder_node import RecorderNode
    ctx, ex = ros()
    section = {'law': 'tvlqr', 'beta': 2.0, 'priority': 0}
    node = Node('controller', context=ctx)
    from std_msgs.msg import Float64
    node.create_publisher(Float64, 'torque', 10)  # the recorder takes state once a torque writer matched
    if declares:
        for k, v in section.items():
            node.declare_parameter(k, v)
    docs = {'params.yaml': {'controller': {'ros__parameters': section}}}
    rec = RecorderNode(context=ctx, param_docs=docs, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('nodes', value='controller')])
    ex.add_node(node)
    ex.add_node(rec)
    t0 = time.monotonic()
    while rec.config is None and time.monotonic() - t0 < 60:
        ex.spin_once(timeout_sec=0.01)
    try:
        got = rec.config['nodes']['controller']
        assert {k: got[k] for k in section} == section
        if declares:
            assert rec.config['parameters_from'] == {} and 'use_sim_time' in got
        else:
            assert rec.config['parameters_from'] == {'controller': "the run's parameter file"}
            assert got == section and rec._fetch[0].refused == rec._fetch[0].MAX_REFUSED
    finally:
        rec.close()
        rec.destroy_node()
        node.destroy_node()


class _Pin:
    """A stand-in StreamPin: refuses while unidentified, then is the owner's or names a stray."""

    def __init__(self) -> None:
        self.state, self.pinned, self.strays, self.owner = 'unknown', set(), {}, 'trajectory'

    def admit(self, now=None):
        return self.state == 'owner'

    def owner_left(self, now=None):
        return False

    def unidentified(self):
        return self.state == 'unknown'

    def poll(self, now=None):
        pass


@pytest.mark.parametrize('turns_out', ['owner', 'stray'])
def test_messages_taken_before_an_endpoint_was_named_are_decided_once_it_is(ros, tmp_path, turns_out):
    """The owner's messages refused while its node name was unknown are not left out as a stray's.

    Found with the upstream ros2 launch on a busy machine: the trajectory's endpoint was named
    3 s late, and 2784 of its reference messages stayed marked; the analysis had no errors.
    """
    from rclpy.parameter import Parameter

    from uaman_ros.recorder_node import RecorderNode
    ctx, ex = ros()
    rec = RecorderNode(context=ctx, parameter_overrides=[Parameter('bag', value=str(tmp_path / 'bag')),
                                                         Parameter('nodes', value='')])
    try:
        pin = rec._pins['reference'] = _Pin()
        for t in (10, 11, 12):
            rec._mark('reference', '/reference', t)
        assert rec.pending_spans == {'reference': [[10, 12]]} and not rec.stray_spans
        rec.settle_pending()  # still not named: nothing decided
        assert rec.pending_spans
        if turns_out == 'owner':
            pin.state, pin.pinned = 'owner', {b'gid'}
        else:
            pin.state, pin.strays = 'stray', {b'gid': 'impostor'}
        rec.settle_pending()
        rec._mark('reference', '/reference', 20)
        assert not rec.pending_spans
        if turns_out == 'owner':
            assert rec.stray_spans == {} and rec.stray_counts == {}
        else:
            assert rec.stray_spans == {'reference': [[10, 12], [20, 20]]}
            assert rec.stray_counts == {'/reference': 4}
    finally:
        rec.close()
        rec.destroy_node()


def test_the_recorder_takes_state_only_once_a_torque_writer_is_matched(ros, tmp_path):
    """The recorder takes state only once a torque writer is matched.

    The plant starts once the recorder takes state: a torque sent before the recorder's torque
    reader matched the controller's writer was missing from the bag (a CI run: the first 17 of
    an external controller's 3000).
    """
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64

    from uaman_ros.recorder_node import RecorderNode
    from uaman_ros.ros_common import QOS_STREAM
    ctx, ex = ros()
    rec = RecorderNode(context=ctx, parameter_overrides=[Parameter('bag', value=str(tmp_path / 'bag')),
                                                         Parameter('nodes', value='')])
    controller = Node('controller', context=ctx)
    ex.add_node(rec)
    ex.add_node(controller)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            ex.spin_once(timeout_sec=0.01)
        assert 'state' not in rec._subs and rec.config is None  # nobody publishes torque yet
        controller.create_publisher(Float64, 'torque', QOS_STREAM)
        t0 = time.monotonic()
        while 'state' not in rec._subs and time.monotonic() - t0 < 20.0:
            ex.spin_once(timeout_sec=0.01)
        assert 'state' in rec._subs and rec.config is not None
        assert rec._subs['torque'].get_publisher_count() == 1
    finally:
        rec.close()
        rec.destroy_node()
        controller.destroy_node()


@pytest.mark.parametrize('writer', ['type', 'qos', 'stray'])
def test_the_recorder_does_not_wait_for_a_torque_writer_that_cannot_match(ros, domain, tmp_path, writer):
    """The recorder does not wait for a torque writer that cannot match.

    A controller publishing Float32 or BEST_EFFORT torques never matches the
    recorder's reader: the recorder takes state at once and says why, where it
    waited config_timeout (30 s) and so delayed the run. A stray's such writer
    does not end the wait for the controller's. (The writer is a participant of
    its own: one participant cannot hold two types of a topic.)
    """
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32, Float64

    from uaman_ros.recorder_node import RecorderNode
    ctx, ex = ros()
    rec = RecorderNode(context=ctx, parameter_overrides=[Parameter('bag', value=str(tmp_path / 'bag')),
                                                         Parameter('nodes', value='')])
    assert rec.p['config_timeout'] >= 30.0
    other = rclpy.Context()
    rclpy.init(context=other, domain_id=domain)
    controller = Node('stray' if writer == 'stray' else 'controller', context=other)
    if writer in ('type', 'stray'):
        controller.create_publisher(Float32, 'torque', 10)
    else:
        controller.create_publisher(Float64, 'torque', QoSProfile(depth=10,
                                                                  reliability=ReliabilityPolicy.BEST_EFFORT))
    ex.add_node(rec)
    try:
        t0 = time.monotonic()
        while 'state' not in rec._subs and time.monotonic() - t0 < (5.0 if writer == 'stray' else 20.0):
            ex.spin_once(timeout_sec=0.01)
        assert rec._subs['torque'].get_publisher_count() == 0
        if writer == 'stray':
            assert 'state' not in rec._subs and rec.config is None and rec._unmatchable_torque() == ''
            assert rec.get_publishers_info_by_topic('/torque')  # the stray's writer was seen all along
            return
        assert 'state' in rec._subs and rec.config is not None
        why = rec._unmatchable_torque()
        assert ('controller: type std_msgs/msg/Float32' if writer == 'type' else 'Best effort') in why
    finally:
        rec.close()
        rec.destroy_node()
        controller.destroy_node()
        rclpy.shutdown(context=other)
