"""Config files: ROS 2 parameter files shared by offline runs and the nodes.

A config holds one ``ros__parameters`` section per node (plant, trajectory,
controller), an optional ``/**`` section for the keys every node shares
(model, model_parameters, allow_unphysical, dt, duration: the run's length,
which every node reads) and a ``run`` section (divergence_bound; its duration
is the ``/**`` one). The same file is passed to the nodes with
``--ros-args --params-file``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from uaman_control import GAIN_LAWS, LAW_KEYS, make_law
from uaman_control.tvlqr import CACHE_ENV, MEMORY, GainCache
from uaman_control.law import Law
from uaman_sim.imperfections import Actuator, Sensor, imperfection_from
from uaman_sim.loop import PlantLoop
from uaman_sim.model import DEFAULTS, Model, make_model
from uaman_sim.plant import Plant
from uaman_config.files import FileRefused, read_text_file
from uaman_config.params import (MARKERS, NODES, SHARED, TRAJECTORY, Param, ParamError, check_combinations,
                                 check_value)
from uaman_traj.build import make_reference
from uaman_traj.cache import reference_cache_dir
from uaman_traj.reference import Reference

__all__ = ['GAIN_LAWS', 'GAIN_REFERENCE_KEYS',
           'Config', 'ConfigError', 'actuator_from', 'check_run_length', 'check_run_memory',
           'gain_reference_from', 'law_from', 'load_config', 'loop_from', 'model_from', 'read_yaml',
           'plant_from',
           'reference_from', 'reference_length',
           'sensor_from']

SECTIONS = ('/**', 'plant', 'trajectory', 'controller', 'run', 'markers')
_SHARED_REFERENCE = tuple(p.name for p in SHARED + TRAJECTORY if p.name != 'duration')
GAIN_REFERENCE_KEYS = _SHARED_REFERENCE + ('law', 'horizon_extension', 'duration')
"""The controller keys that ``gain_reference_from`` depends on."""


MESSAGE_LIMIT = 400
"""Characters of a refusal kept in its message (a quoted value can be huge: an alias bomb)."""
ALIAS_LIMIT = 10_000
"""Nodes a config may hold once its YAML aliases are expanded (a real config: about 100)."""


class ConfigError(ValueError):
    """A config file is refused; the message names the file and the key.

    The message is at most MESSAGE_LIMIT characters: a longer one is cut, saying how long it was.
    """

    def __init__(self, message: str) -> None:
        if len(message) > MESSAGE_LIMIT:
            message = f'{message[:MESSAGE_LIMIT]}... (message cut, {len(message)} characters)'
        super().__init__(message)


class _Loader(yaml.SafeLoader):
    """YAML with the floats of YAML 1.2 besides PyYAML's YAML 1.1 ones.

    The YAML 1.2 floats are ``1e3``, ``1.0e308``, as the ROS parameter parser reads them.
    """


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float', re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$'),
    list('-+0123456789.'))


def _expanded_size(root: yaml.Node, limit: int) -> int | None:
    """Nodes of the document with its aliases expanded, or None past ``limit`` (or a cycle)."""
    size: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    open_: set[int] = set()
    while stack:
        node, done = stack.pop()
        if isinstance(node, yaml.ScalarNode):
            size[id(node)] = 1
            continue
        kids = ([c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode)
                else list(node.value))
        if done:
            open_.discard(id(node))
            size[id(node)] = 1 + sum(size[id(c)] for c in kids)
            if size[id(node)] > limit:
                return None
            continue
        if id(node) in size:
            continue
        if id(node) in open_:
            return None  # an alias inside its own anchor
        open_.add(id(node))
        stack.append((node, True))
        stack.extend((c, False) for c in kids if id(c) not in size)
    return size[id(root)]


def parse_yaml(text: str, source: str) -> Any:
    """Parse a YAML document (YAML 1.2 floats).

    Refused with a ConfigError naming ``source`` when it is not YAML, nests too deeply or
    expands its aliases past ALIAS_LIMIT nodes.
    """
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node, ALIAS_LIMIT) is None:
            raise ConfigError(f'{source}: refused: its YAML aliases expand past {ALIAS_LIMIT} '
                              'values (an alias bomb?) or refer to themselves')
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{source}: not valid YAML: {exc}') from None
    except RecursionError:
        raise ConfigError(f'{source}: not a config: brackets or blocks nested too deeply') from None
    finally:
        loader.dispose()


def read_yaml(path: str | Path, *, what: str = 'config') -> Any:
    """Read and parse a YAML file a user named (files.read_text_file's checks, then parse_yaml).

    ConfigError names the file: not a regular file, over files.MAX_FILE_BYTES, not text, not YAML.
    """
    try:
        text = read_text_file(path, what=what)
    except FileRefused as exc:
        raise ConfigError(str(exc)) from None
    return parse_yaml(text, str(path))


# -- the parts, from one node's resolved parameter values (a config section or
#    a node's ROS parameters): the offline runs and the nodes build them alike

def model_from(p: dict[str, Any]) -> Model:
    """Return the model of the shared keys, with ``model_error`` applied where given."""
    params = p['model_parameters'] or None
    err = p.get('model_error') or []
    if err:
        base = list(params or DEFAULTS.get(p['model'], ()))
        if len(err) != len(base):
            raise ValueError(f'model_error must hold one relative error per parameter of '
                             f'{p["model"]} ({len(base)}), got {len(err)}')
        params = [a * (1.0 + d) for a, d in zip(base, err)]
    return make_model(p['model'], params, allow_unphysical=p['allow_unphysical'])


def plant_from(p: dict[str, Any]) -> Plant:
    """Return the plant section's plant: model, integrator, friction and initial state."""
    return Plant(model_from(p), integrator=p['integrator'], dt=p['dt'], friction=p['friction'],
                 state=list(p['initial_position']) + list(p['initial_velocity']))


def sensor_from(p: dict[str, Any]) -> Sensor | None:
    """Return the plant's measurement imperfections, or None when all are off."""
    return imperfection_from('sensor', p)


def actuator_from(p: dict[str, Any]) -> Actuator | None:
    """Return the plant's actuator delay and saturation, or None when both are off."""
    return imperfection_from('actuator', p)


def loop_from(p: dict[str, Any], *, say: Callable[[str, str], None], refuse: Callable[[str, str], None],
              holding: Callable[[], str], admit: Callable[[float], str]) -> PlantLoop:
    """Return the plant node's loop for its parameters p, with the node's hooks (uaman_sim.loop.PlantLoop)."""
    return PlantLoop(plant_from(p), mode=p['mode'], duration=p['duration'], sensor=sensor_from(p),
                     actuator=actuator_from(p), torque_timeout=p['torque_timeout'],
                     safe_torque=p['safe_torque'], position_bound=p['position_bound'],
                     velocity_bound=p['velocity_bound'], extra_torque_window=p['extra_torque_window'],
                     stall_timeout=p['stall_timeout'], say=say, refuse=refuse, holding=holding, admit=admit)


UNBOUNDED_LENGTH = 10.0
"""Length (s) a reference is first sampled for when the run's duration is 0 (until stopped)."""


def reference_length(duration: float) -> float:
    """Return the length (s) of the reference for a run of ``duration`` s.

    That is 1 s more (a last torque's lookup, as offline), UNBOUNDED_LENGTH + 1 s for a run
    until stopped.
    """
    return (duration if duration > 0 else UNBOUNDED_LENGTH) + 1.0


def reference_from(p: dict[str, Any], *, duration: float) -> Reference:
    """Return the trajectory section's reference, sampled on [0, duration].

    Transfers come from the plans kept in reference_cache_dir().
    """
    return make_reference(model_from(p), kind=p['kind'], dt=p['dt'], duration=duration,
                          q1_0=p['q1_0'], phi=p['phi'], waypoints=p['waypoints'], times=p['times'],
                          alphas=p['alphas'], cache_dir=reference_cache_dir())


def _gain_extension(law: str, kind: str, horizon_extension: float) -> float:
    # along the periodic orbit the Riccati horizon past the run follows the orbit itself
    return horizon_extension if law in GAIN_LAWS and kind == 'acrobot_orbit' else 0.0


def gain_reference_from(p: dict[str, Any]) -> Reference | None:
    """Return the controller's own copy of the streamed reference, for laws with gains (else None).

    Built from the controller's reference keys (GAIN_REFERENCE in params) on
    the nominal model (``model_error`` is the law's, not the reference's).
    """
    if p['law'] not in GAIN_LAWS:
        return None
    extension = _gain_extension(p['law'], p['kind'], p['horizon_extension'])
    duration = reference_length(p['duration']) + extension
    return reference_from(p | {'model_error': []}, duration=duration)


_GAIN_CACHES: dict[str, GainCache] = {}


def gain_cache() -> GainCache:
    """Return the gain cache of this process: on disk in $UAMAN_GAIN_CACHE where it is set, else in memory."""
    directory = os.environ.get(CACHE_ENV, '')
    if directory not in _GAIN_CACHES:
        if directory:
            # named after gains were computed in memory (the controller's worker names it after its
            # start-up law): they stay valid (keys hash the inputs), so a later law reuses them
            cache = GainCache(directory)
            cache.keep_from(MEMORY)
        else:
            cache = MEMORY
        _GAIN_CACHES[directory] = cache
    return _GAIN_CACHES[directory]


def law_from(p: dict[str, Any], reference: Reference | None = None, *,
             plant_integrator: str = 'euler') -> Law:
    """Return the controller section's law with its own keys (LAW_KEYS); gains kept in gain_cache()."""
    extra = {'cache': gain_cache()} if p['law'] in GAIN_LAWS else {}
    return make_law(model_from(p), reference, law=p['law'], plant_integrator=plant_integrator,
                    **{k: p[k] for k in LAW_KEYS[p['law']]}, **extra)


@dataclass
class Config:
    """Resolved parameters of every node, defaults filled in."""

    plant: dict[str, Any]
    trajectory: dict[str, Any]
    controller: dict[str, Any]
    run: dict[str, Any]
    source: str = '<defaults>'
    _cache: dict = field(default_factory=dict, repr=False)

    def model(self, node: str = 'plant') -> Model:
        """Return the node's model; the controller's with its ``model_error`` applied."""
        return model_from(getattr(self, node))

    def make_sensor(self) -> Sensor | None:
        """Return the plant's sensor, or None when it is exact."""
        return sensor_from(self.plant)

    def make_actuator(self) -> Actuator | None:
        """Return the plant's actuator, or None when it is ideal."""
        return actuator_from(self.plant)

    def make_plant(self) -> Plant:
        """Return the plant (model, friction, integrator, dt)."""
        return plant_from(self.plant)

    def make_reference(self) -> Reference:
        """Return the trajectory's reference for the run's duration (and the gains' extension), built once."""
        if 'reference' not in self._cache:
            p, c = self.trajectory, self.controller
            extra = _gain_extension(c['law'], p['kind'], c['horizon_extension'])
            self._cache['reference'] = reference_from(
                p, duration=reference_length(self.run['duration']) + extra)
        return self._cache['reference']

    def make_law(self, reference: Reference | None = None) -> Law:
        """Return the controller's law along ``reference`` (default: this config's)."""
        return law_from(self.controller, reference or self.make_reference(),
                        plant_integrator=self.plant['integrator'])

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """Return the sections plant, trajectory, controller and run."""
        return {'plant': self.plant, 'trajectory': self.trajectory,
                'controller': self.controller, 'run': self.run}

    def with_overrides(self, node: str, **values: Any) -> 'Config':
        """Return a copy with some parameters of one node changed (validated)."""
        sections = {k: dict(v) for k, v in self.as_dict().items()}
        table = {p.name: p for p in NODES[node]}
        for key, value in values.items():
            if key not in table:
                raise ConfigError(f'{node} has no parameter {key!r}')
            sections[node][key] = check_value(table[key], value)
            if key == 'duration':  # one run length for every node
                for other in sections.values():
                    other['duration'] = sections[node][key]
        check_combinations(node, sections[node])
        return Config(**sections, source=self.source)


def resolve(raw: dict[str, Any], source: str = '<dict>') -> Config:
    """Validate a parsed parameter file and fill in defaults."""
    if not isinstance(raw, dict):
        raise ConfigError(f'{source}: a config file is a mapping of node names to '
                          '{ros__parameters: ...}')
    for key in raw:
        if key not in SECTIONS:
            raise ConfigError(f'{source}: unknown section {key!r}; expected {list(SECTIONS)}')
    sections: dict[str, dict[str, Any]] = {}
    for name, body in raw.items():
        if not isinstance(body, dict) or set(body) != {'ros__parameters'} or not isinstance(
                body['ros__parameters'], dict):
            raise ConfigError(f'{source}: section {name!r} must hold exactly one mapping '
                              '"ros__parameters"')
        sections[name] = body['ros__parameters']
    # the markers node reads its section itself (ros2 launch ... markers:=true): checked, not kept
    _checked(f'{source}: markers', SHARED + MARKERS, sections.pop('markers', {}))
    # /** reaches every node that declares the key, as in ROS
    shared = dict(sections.get('/**', {}))
    # one run length for every node: /** duration (an older file's run.duration is taken too)
    for name, body in sections.items():
        if name not in ('/**', 'run') and 'duration' in body:
            raise ConfigError(f'{source}: {name}: duration is the run\'s length, the same for every '
                              'node: give it under /** (the nodes of a run never disagree on it)')
    run_duration = sections.get('run', {}).get('duration')
    if 'duration' in shared and run_duration is not None and run_duration != shared['duration']:
        raise ConfigError(f"{source}: run: duration = {run_duration!r} differs from /**: "
                          f"duration = {shared['duration']!r}; give it once, under /**")
    if 'duration' not in shared and run_duration is not None:
        shared['duration'] = run_duration
    if 'duration' in shared:
        sections['run'] = {**sections.get('run', {}), 'duration': shared['duration']}
    declared = {p.name for node in ('plant', 'trajectory', 'controller') for p in NODES[node]}
    for key in shared:
        if key not in declared:
            raise ConfigError(f'{source}: /**: unknown parameter {key!r}; no node declares it')
    out: dict[str, dict[str, Any]] = {}
    for node, table in NODES.items():
        names = {p.name for p in table}
        given = {k: v for k, v in shared.items() if k in names} if node != 'run' else {}
        given.update(sections.get(node, {}))
        values = _checked(f'{source}: {node}', table, given)
        for p in table:
            values.setdefault(p.name, list(p.default) if isinstance(p.default, list) else p.default)
        try:
            check_combinations(node, values)
        except ParamError as exc:
            raise ConfigError(f'{source}: {node}: {exc}') from None
        if node in ('trajectory', 'controller') and values['kind'] == 'transfers':
            _check_transfers(values, f'{source}: {node}')
        out[node] = values
    cfg = Config(**out, source=source)
    for node in ('plant', 'trajectory', 'controller'):
        try:
            cfg.model(node)
        except ValueError as exc:
            raise ConfigError(f'{source}: {node}: {exc}') from None
    c = cfg.controller
    if c['law'] in GAIN_LAWS:
        pairs = [('trajectory', k) for k in _SHARED_REFERENCE] + [('plant', 'integrator')]
        for node, key in pairs:
            if c[key] != getattr(cfg, node)[key]:
                raise ConfigError(
                    f"{source}: controller: law {c['law']} computes its gains along its own copy of "
                    f"the reference, but its {key} = {c[key]!r} differs from the {node}'s "
                    f'{getattr(cfg, node)[key]!r}: give {key} under /** so that both nodes share it')
    return cfg


def _checked(where: str, table: tuple[Param, ...], given: dict[str, Any]) -> dict[str, Any]:
    """Return the values ``given`` for the parameters of ``table``, checked (ConfigError naming ``where``)."""
    params = {p.name: p for p in table}
    values = {}
    for key, value in given.items():
        if key not in params:
            raise ConfigError(f'{where}: unknown parameter {key!r}; known: {sorted(params)}')
        try:
            values[key] = check_value(params[key], value)
        except ParamError as exc:
            raise ConfigError(f'{where}: {exc}') from None
        except OverflowError:  # an integer too large for a double
            raise ConfigError(f'{where}: {key} = an integer of {len(str(value))} digits '
                              'is too large for a floating-point number') from None
    return values


def _check_transfers(p: dict[str, Any], where: str) -> None:
    """Waypoints and times of a transfers reference: two or more, times from 0 up (eqs. 38-41)."""
    wp, times = p['waypoints'], p['times']
    if len(times) < 2:
        raise ConfigError(f'{where}: times: transfers need at least two waypoints and their times, '
                          f'got {len(times)} times')
    if len(wp) != 2 * len(times):
        raise ConfigError(f'{where}: waypoints must hold one (q_a, q_u) pair per entry of times: '
                          f'{len(wp)} numbers for {len(times)} times')
    if times[0] < 0.0 or any(b <= a for a, b in zip(times, times[1:])):
        raise ConfigError(f'{where}: times must start at 0 s or later and increase, got {times}')


BYTES_PER_STEP = {'paper': 500, 'gains': 1700}
"""Memory an offline run holds per control step (B): measured with tracemalloc over 10 s runs of
config/acrobot.yaml (485) and config/acrobot_tvlqr.yaml (1626, the gains along the reference)."""


def check_run_length(cfg: Config, duration: float) -> int:
    """Refuse (ConfigError) a run shorter than one plant step; returns its steps, round(duration / dt)."""
    steps = round(duration / cfg.plant['dt'])
    if steps < 1:
        raise ConfigError(f"{cfg.source}: run: duration {duration:g} s is shorter than one plant step "
                          f"(dt = {cfg.plant['dt']:g} s): give a duration of at least {cfg.plant['dt']:g} s")
    return steps


def check_run_memory(cfg: Config, duration: float, *, limit: int | None = None) -> int:
    """Refuse (ConfigError, with the estimate) a run whose traces would not fit in memory.

    Estimate: BYTES_PER_STEP x (duration / dt) steps; ``limit`` in bytes, default half the
    machine's physical memory. Returns the estimate (B).
    """
    steps = math.ceil(duration / cfg.plant['dt'])
    per = BYTES_PER_STEP['gains' if cfg.controller['law'] in GAIN_LAWS else 'paper']
    need = steps * per
    if limit is None:
        limit = os.sysconf('SC_PHYS_PAGES') * os.sysconf('SC_PAGE_SIZE') // 2
    if need > limit:
        raise ConfigError(f"{cfg.source}: run: duration {duration:g} s at dt = {cfg.plant['dt']:g} s "
                          f'is {steps} steps, about {need / 1e9:.1f} GB in memory (more than '
                          f'{limit / 1e9:.1f} GB, half of this machine\'s): shorten the run or raise dt')
    return need


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Read and validate a config file; errors name the file and the key.

    ``overrides``: ``SECTION.KEY=VALUE`` items (VALUE in YAML, e.g.
    ``controller.eta=2.0``, ``/**.dt=0.0005``) set before the validation, so
    they are checked as the file is.
    """
    path = Path(path)
    raw = read_yaml(path)
    if raw is None:
        if not overrides:
            raise ConfigError(f'{path}: the config is empty (no section, or only comments): every node '
                              'would run on its defaults; to do that on purpose write {} in it')
        raw = {}
    if overrides and not isinstance(raw, dict):
        return resolve(raw, str(path))  # which names the problem
    for item in overrides:
        name, sep, value = item.partition('=')
        section, dot, key = name.rpartition('.')
        if not (sep and dot and section and key):
            raise ConfigError(f'--set {item!r}: expected SECTION.KEY=VALUE, e.g. controller.eta=2.0')
        parsed = parse_yaml(value, f'--set {item!r}: the value')
        raw.setdefault(section, {'ros__parameters': {}}).setdefault('ros__parameters', {})[key] = parsed
    return resolve(raw, str(path) + ''.join(f' --set {o}' for o in overrides))
