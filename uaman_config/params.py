"""The parameters of every node: one table for config files and ROS.

Each node declares its ROS parameters from this table (with descriptors), and
``uaman simulate`` validates config files against it, so configuration keys
and ROS parameter names are the same words.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from uaman_control.registry import DEFAULT_LAW, LAW_DEFAULTS, LAWS, laws_with_option

__all__ = ['BAG_STORAGES', 'GAIN_REFERENCE', 'MODES', 'NODES', 'RECORDER', 'REALTIME', 'SHARED', 'Param',
           'ParamError', 'check_combinations', 'check_value']


class ParamError(ValueError):
    """A parameter value is refused; the message says which and why."""


@dataclass(frozen=True)
class Param:
    """One parameter: name, default (its type is the parameter's), description, limits."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    length: int | None = None  # fixed length of an array parameter

    @property
    def kind(self) -> type:
        """The Python type of the value: bool, float, int, str or list (the default's)."""
        return type(self.default)


def _check_range(p: Param, value: float) -> None:
    if p.range and not p.range[0] <= value <= p.range[1]:
        raise ParamError(f'{p.name} = {value} is outside its range [{p.range[0]}, {p.range[1]}]')


def check_value(p: Param, value: Any) -> Any:
    """Return value converted to the parameter's type, or raise ParamError."""
    kind = p.kind
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f'{p.name} must be a floating-point number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f'{p.name} must be finite, got {value!r}')
        _check_range(p, value)
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ParamError(f'{p.name} must be true or false, got {value!r}')
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(f'{p.name} must be an integer, got {value!r}')
        _check_range(p, value)
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ParamError(f'{p.name} must be a string, got {value!r}')
        if p.choices and value not in p.choices:
            raise ParamError(f'{p.name} = {value!r} is not one of {list(p.choices)}')
        return value
    # arrays of floats
    if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ParamError(f'{p.name} must be a list of numbers, got {value!r}')
    out = [float(v) for v in value]
    if not all(math.isfinite(v) for v in out):
        raise ParamError(f'{p.name} must hold finite numbers, got {value!r}')
    if p.length is not None and len(out) != p.length:
        raise ParamError(f'{p.name} must hold {p.length} numbers, got {len(out)}')
    if p.range and not all(p.range[0] <= v <= p.range[1] for v in out):
        raise ParamError(f'{p.name} = {out} has entries outside [{p.range[0]}, {p.range[1]}]')
    return out


_BIG = 1.0e4

MODES = ('realtime', 'lockstep')
"""The clock modes of a run (the nodes' ``mode``, ``uaman run --mode``, the launch argument)."""

SHARED = (
    Param('model', 'acrobot', 'arm model: acrobot (class I, eq. 31) or planar (class II, eq. 37)',
          choices=('acrobot', 'planar'), read_only=True),
    Param('model_parameters', [], 'lumped parameters a1.. of the model (kg m^2, N m); empty: the '
          'default set (Acrobot with the corrected a3 = 0.00338)', read_only=True),
    Param('allow_unphysical', False, 'accept parameters whose inertia matrix is not positive '
          'definite (Property 1), such as the printed Acrobot a3 = 0.0338', read_only=True),
    Param('dt', 0.001, 'control and integration period (s)', range=(1e-5, 0.1), read_only=True),
    Param('duration', 10.0, 'length of the run (s), one value for every node (give it under /**): '
          'the plant stops after it, the trajectory samples its reference for it and 1 s more, '
          'the tvlqr laws compute their gains along that; 0: until stopped', range=(0.0, 1.0e6),
          read_only=True),
)

PLANT = (
    Param('integrator', 'euler', 'fixed-step integrator: euler or rk4', choices=('euler', 'rk4'),
          read_only=True),
    Param('friction', [0.0, 0.0], 'viscous friction per joint, plant only (N m s/rad)',
          range=(0.0, 10.0), length=2, read_only=True),
    Param('initial_position', [0.5, math.pi - 0.2], 'initial joint angles q(0) (rad)',
          length=2, read_only=True),
    Param('initial_velocity', [0.0, 0.0], "initial joint velocities q'(0) (rad/s)",
          length=2, read_only=True),
)

IMPERFECTIONS = (
    # measurement and actuator imperfections (uaman_sim.imperfections), all off by default
    Param('position_noise_std', 0.0, 'standard deviation of white Gaussian noise added to the '
          'measured joint angles (rad); 0: exact positions', range=(0.0, 1.0), read_only=True),
    Param('noise_seed', 0, 'seed of the position noise generator', range=(0, 2 ** 31 - 1),
          read_only=True),
    Param('velocity_filter', 0.0, 'measure velocities by differences of the measured angles '
          'through a first-order low-pass with this cut-off (Hz); 0: exact velocities',
          range=(0.0, 1.0e5), read_only=True),
    Param('delay_steps', 0, 'the plant applies each torque this many control steps after it was '
          'computed (zero torque until the first one arrives); 0: no delay', range=(0, 1000),
          read_only=True),
    Param('actuator_torque_limit', 0.0, 'the actuator saturates the applied torque to +-limit '
          '(N m), whatever the controller asks; 0: no limit', range=(0.0, _BIG), read_only=True),
)

PLANT_NODE = (
    Param('mode', 'realtime', 'clock mode: realtime (1 kHz on the wall clock, late steps still '
          'integrated) or lockstep (publishes /clock, one step per received torque)',
          choices=MODES, read_only=True),
    Param('stats_file', '', 'write loop statistics (JSON) here at shutdown; empty: none',
          read_only=True),
    Param('wait_for', '', 'comma-separated names of nodes (such as a recorder) that must subscribe '
          'to the state before the run starts, besides the controller', read_only=True),
    Param('torque_timeout', 0.1, 'real time: apply safe_torque while the last torque is older than '
          'this (s); 0: never', range=(0.0, 60.0), read_only=True),
    Param('startup_timeout', 60.0, 'seconds the plant waits at start for its controller (torque_source) '
          'and the wait_for nodes; then it exits (code 1) naming who is missing; 0: wait forever',
          range=(0.0, 86400.0), read_only=True),
    Param('stall_timeout', 30.0, 'lockstep: the run ends as stalled when no torque has answered the '
          'state for this long (wall time, s; the state is sent again every 2 s meanwhile); '
          '0: wait forever', range=(0.0, 3600.0), read_only=True),
    Param('safe_torque', 0.0, 'torque applied while the torque watchdog has tripped (N m)',
          range=(-_BIG, _BIG), read_only=True),
    Param('position_bound', 4.0 * math.pi, 'the run stops as diverged when a joint angle leaves '
          '+-bound (rad; default two turns); 0: no bound (a non-finite state always stops it)',
          range=(0.0, 1.0e6), read_only=True),
    Param('velocity_bound', 500.0, 'the run stops as diverged when a joint velocity leaves +-bound '
          '(rad/s); 0: no bound', range=(0.0, 1.0e7), read_only=True),
    Param('torque_source', '', 'the only node whose torque is applied; empty: the controller the '
          'plant started with. While any other node publishes torque, every torque is refused',
          read_only=True),
    Param('extra_torque_window', 0.0, 'lockstep: wait this long (s) after a torque before the step, '
          'and count a torque that comes meanwhile as a second answer to the same state (refused, '
          'rejected_torque_extra); uaman conform sets it; 0: off', range=(0.0, 1.0), read_only=True),
)


def _law(name: str, description: str, **limits: Any) -> Param:
    """Return a law key's parameter, its default the registry's (uaman_control.registry.LAW_DEFAULTS)."""
    default = LAW_DEFAULTS[name]
    return Param(name, list(default) if isinstance(default, list) else default, description, **limits)


TRAJECTORY = (
    Param('kind', 'acrobot_orbit', 'reference: acrobot_orbit (eqs. 33-36) or transfers '
          '(eqs. 38-41)', choices=('acrobot_orbit', 'transfers'), read_only=True),
    Param('q1_0', 0.3, 'acrobot_orbit: q_r1(0), at rest (rad)', range=(-3.0, 3.0), read_only=True),
    Param('phi', math.pi, 'acrobot_orbit: virtual constraint y = 2 q1 + q2 - phi (rad)',
          range=(-10.0, 10.0), read_only=True),
    Param('waypoints', [-math.pi / 6, math.pi / 6, 0.0, 0.0, 0.0, math.pi / 2],
          'transfers: static configurations as flat (q_a, q_u) pairs (rad)', read_only=True),
    Param('times', [0.0, 5.0, 10.0], 'transfers: time of each waypoint (s)', read_only=True),
    Param('alphas', [], 'transfers: alpha1, alpha2 of eq. 38 as flat pairs, one per transfer, run as '
          "given (e.g. Table 1's, as printed; the end residual they leave is reported); empty: solved "
          'by shooting', read_only=True),
)

CONTROLLER = (
    Param('law', DEFAULT_LAW, 'control law: ' + ', '.join(f'{n} ({s.summary})' for n, s in LAWS.items()),
          choices=tuple(LAWS)),
    _law('gamma', 'paper law: error gain gamma in s = e\' + gamma e (1/s)', range=(0.0, _BIG)),
    _law('alpha', 'paper law: surface gain alpha (1/s)', range=(0.0, _BIG)),
    _law('eta', 'paper law: switching gain eta (rad/s^2)', range=(0.0, _BIG)),
    _law('torque_limit', 'saturate the torque to +-limit (N m); 0: no limit',
         range=(0.0, _BIG)),
    _law('boundary_layer', 'paper law: epsilon of sat(z / epsilon) instead of z / |z|; '
         '0: the paper\'s discontinuous law', range=(0.0, _BIG)),
    _law('q_weights', 'tvlqr: state weights (q1, q2, dq1, dq2) of '
         'Q = diag(q_weights) dt', range=(0.0, _BIG), length=4),
    _law('r_weight', 'tvlqr: torque weight of R = r_weight dt (> 0)', range=(1e-9, _BIG)),
    _law('beta', 'tvlqr: prescribed decay rate (1/s), the model scaled by exp(beta dt); '
         'needs a stabilisable linearisation (0 for class II, which loses controllability at rest)',
         range=(0.0, 100.0)),
    _law('horizon_extension', 'tvlqr: the Riccati horizon runs this long past the '
         "reference's last sample, held (s)", range=(0.0, 600.0)),
    _law('discretisation', "tvlqr: discrete model, euler (I + dt A) or zoh (exact hold, "
         "for rk4); auto: match the plant's integrator", choices=('auto', 'euler', 'zoh')),
    _law('integral_weight', "tvlqr: weight of the integral of the actuated joint's error "
         '(integral action); 0: off', range=(0.0, _BIG)),
    _law('smc_eta', 'tvlqr_smc: switching gain eta of -eta sign(K e) (N m)', range=(0.0, _BIG)),
    _law('smc_boundary_layer', 'tvlqr_smc: phi of sat(K e / phi) instead of sign (N m); '
         '0: discontinuous', range=(0.0, _BIG)),
    Param('model_error', [], "relative errors of the controller's model parameters, "
          'a_i (1 + model_error_i), one per parameter (the plant keeps its own); empty: none',
          range=(-0.9, 10.0), read_only=True),
)

TRAJECTORY_NODE = (
    Param('lookahead', 500, 'samples published ahead of the plant (at most 1000, the QoS depth)',
          range=(1, 1000), read_only=True),
)

GAIN_REFERENCE = tuple(
    replace(p, description='laws with precomputed gains (tvlqr, tvlqr_smc) build the reference the '
            'trajectory node streams, so these must equal its values (give them under /**): '
            + p.description)
    for p in TRAJECTORY + PLANT[:1])
"""The controller's copy of the reference (and the plant's integrator) for gains."""

RUN = (
    Param('duration', 10.0, 'length of the run (s): the /** duration (give it there)',
          range=(0.0, 3600.0)),
    Param('divergence_bound', 1.0, 'a run stops as diverged once a joint\'s |error| exceeds this '
          '(rad)', range=(0.01, 1.0e6)),
)

REALTIME = (
    Param('priority', 50, 'real time: SCHED_FIFO priority (1..99) of every thread of the node\'s process, '
          'memory locked, as ros2_control does; where not permitted one warning names the fix and the '
          'node runs on; 0: the default scheduler. Not in lockstep (mode lockstep or use_sim_time)',
          range=(0, 99), read_only=True),
)
"""The loop's nodes (plant, controller, trajectory; the recorder's are RECORDER)."""

MARKERS = (
    Param('display_rate', 30.0, 'markers published per second at most, on the wall clock (Hz)',
          range=(0.1, 1000.0), read_only=True),
    Param('frame_id', 'world', 'frame of the markers: base joint at the origin, the Acrobot in its '
          'x-z plane (z up), the planar arm in its x-y plane', read_only=True),
    Param('link_lengths', [], 'drawn link lengths (l1, l2) (m); empty: 1 m each (lumped model '
          'parameters hold no lengths)', range=(1e-3, 1e3), read_only=True),
    Param('ghost_alpha', 0.35, 'opacity of the reference ghost (0 transparent, 1 opaque)',
          range=(0.0, 1.0), read_only=True),
)
"""The markers node's own parameters (beyond the shared keys of /**)."""

VIEW = (
    Param('port', 8765, 'TCP port of the Foxglove WebSocket server (the app\'s default 8765)',
          range=(1, 65535), read_only=True),
    Param('host', '127.0.0.1', 'address the server listens on (127.0.0.1: this machine only)',
          read_only=True),
    Param('scene_rate', 50.0, 'arm scenes (SceneUpdate, FrameTransforms) per simulated second at most '
          '(Hz)', range=(0.1, 1000.0), read_only=True),
    Param('plot_rate', 100.0, 'samples of q, q_r, e, u and the switching term per simulated second at '
          'most (Hz)', range=(0.1, 1000.0), read_only=True),
    Param('backlog', 1024, 'messages the server buffers per client; a client that does not read loses '
          'the oldest', range=(16, 1000000), read_only=True),
    Param('controller_name', 'controller', 'the node whose run-time parameters the view serves',
          read_only=True),
    Param('diagnostics', True, 'publish its own status on /diagnostics (the run\'s view); false for a view '
          'that joins a run (uaman view --domain): the run\'s recorder takes /diagnostics from the run\'s '
          'nodes only, and would leave the run\'s diagnostics out while another node publishes there',
          read_only=True),
)
"""The view node's own parameters (besides the shared keys and frame_id, link_lengths, ghost_alpha)."""

BAG_STORAGES = ('mcap', 'sqlite3')
"""The storages of a bag (rosbag2's plugins; uaman_bags maps each to its rosbags writer)."""

RECORDER = (
    Param('bag', '', 'bag directory to create (must not exist); empty: bag_<date>-<time> here',
          read_only=True),
    Param('storage', 'mcap', 'storage of the bag', choices=BAG_STORAGES, read_only=True),
    Param('nodes', 'plant,trajectory,controller', "comma-separated names of the nodes whose parameters "
          "go into the bag's configuration; the recorder subscribes to state once it holds them and a "
          'torque publisher is matched (or the graph holds only torque publishers that cannot match, '
          'or after config_timeout)', read_only=True),
    Param('run', '', 'JSON of the run section (duration, divergence_bound) the analysis applies',
          read_only=True),
    Param('source', '', 'the config file the run was made from (recorded, not read)', read_only=True),
    Param('stats_file', '', 'write the message count per topic (JSON) here at close; empty: none',
          read_only=True),
    Param('flush_period', 1.0, 'seconds between flushes of the bag to its file (what a SIGKILL can lose)',
          range=(0.0, 3600.0), read_only=True),
    Param('config_timeout', 30.0, 'seconds to wait for the parameters of the nodes before recording anyway',
          range=(0.0, 3600.0), read_only=True),
    Param('controller', 'controller', "the node whose torque and switch_torque are the run's (the plant's "
          'torque_source; uaman run --controller NAME)', read_only=True),
    Param('external', False, "the controller is not uaman's (docs/contract.md): its parameters, where it "
          'offers any, are recorded as they come, never waited for; the configuration says '
          '"controller: external NAME"', read_only=True),
    Param('controller_command', '', 'the command that started the external controller (recorded, not run)',
          read_only=True),
    Param('priority', 0, "SCHED_FIFO priority 1..99 of the process, memory locked (uaman run gives the "
          "loop's priority - 1 in realtime); 0: the default scheduler", range=(0, 99), read_only=True),
)
"""The recorder's parameters (it declares none of the shared keys)."""

NODES: dict[str, tuple[Param, ...]] = {
    'plant': SHARED + PLANT + IMPERFECTIONS + PLANT_NODE + REALTIME,
    'trajectory': SHARED + TRAJECTORY + TRAJECTORY_NODE + REALTIME,
    'controller': SHARED + CONTROLLER + GAIN_REFERENCE + REALTIME,
    'run': RUN,
}


_ONLY_WITH = tuple((key, laws_with_option(key)) for key in dict.fromkeys(
    k for spec in LAWS.values() for k in spec.options))
"""Options off at 0 and the laws that use them (uaman_control.registry)."""


def check_combinations(node: str, values: dict[str, Any]) -> None:
    """Refuse combinations of valid values that make no sense together (ParamError)."""
    if node == 'plant':
        _check_initial_state(values)
    if node != 'controller':
        return
    law = values['law']
    for key, laws in _ONLY_WITH:
        if values[key] > 0.0 and law not in laws:
            raise ParamError(f"{key} = {values[key]} applies only to {' or '.join(laws)}, "
                             f'not to law {law!r}: set it to 0.0 or choose law {laws[0]!r}')


def _check_initial_state(values: dict[str, Any]) -> None:
    """Refuse an initial state outside the plant's own bounds: the run would stop as diverged at t = 0."""
    for key, bound_key in (('initial_position', 'position_bound'), ('initial_velocity', 'velocity_bound')):
        bound = values.get(bound_key, 0.0)
        state = values.get(key) or []
        if bound and any(abs(v) > bound for v in state):
            raise ParamError(f'{key} = {list(state)} lies outside {bound_key} = {bound:g}: the run would '
                             f'stop as diverged at t = 0; give a {key} within +-{bound:g} '
                             f'or raise {bound_key}')


def _cell(v: Any) -> str:
    text = repr(v) if isinstance(v, str) else str(v).replace("'", '')
    return text.replace('|', '\\|')


def markdown_table() -> str:
    """Return the parameter table as Markdown: one row per parameter and description, the nodes declaring it.

    docs/parameters.md holds this output (test/test_docs.py checks it):
    ``python -m uaman_config.params > docs/parameters.md`` after a change.
    """
    rows: dict[tuple[str, str], tuple[Param, list[str]]] = {}
    for node, params in {**NODES, 'recorder': RECORDER}.items():
        for p in params:
            rows.setdefault((p.name, p.description), (p, []))[1].append(node)
    lines = ['| parameter | nodes | default | range or choices | description |', '|---|---|---|---|---|']
    for p, nodes in rows.values():
        limits = (f'[{p.range[0]:g}, {p.range[1]:g}]' if p.range
                  else ', '.join(p.choices) if p.choices else '')
        flags = ' (read-only at run time)' if p.read_only else ''
        lines.append(f'| `{p.name}` | {", ".join(nodes)} | `{_cell(p.default)}` | {limits} | '
                     f"{p.description.replace('|', chr(92) + '|')}{flags} |")
    return '\n'.join(lines) + '\n'


PARAMETERS_DOC_HEAD = """# Parameters

Every parameter of every node, generated from the one parameter table
(`uaman_config/params.py`; regenerate with `python -m uaman_config.params > docs/parameters.md`,
`test/test_docs.py` checks it). The `run` rows are the config's `run` section, read by
`uaman run`, `uaman simulate` and the recorder. A config file gives shared keys under `/**`
and a node's own keys under its name; [configuration](configuration.md) says how, and
[nodes](nodes.md) which parameters change at run time.

"""

if __name__ == '__main__':
    print(PARAMETERS_DOC_HEAD + markdown_table(), end='')
