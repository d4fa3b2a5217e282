"""Config files: ROS 2 parameter files shared by offline runs and the nodes.

A config holds one ``ros__parameters`` section per node (plant, trajectory,
controller), an optional ``/**`` section for the keys every node shares
(model, model_parameters, allow_unphysical, dt, duration: the run's length,
which every node reads) and a ``run`` section (divergence_bound; its duration
is the ``/**`` one). The same file is passed to the nodes with
``--ros-args --params-file``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from uaman_control import LAW_KEYS, make_law
from uaman_control.law import Law
from uaman_sim.imperfections import Actuator, Sensor
from uaman_sim.model import DEFAULTS, Model, make_model
from uaman_sim.plant import Plant
from uaman_config.params import MARKERS, NODES, SHARED, ParamError, check_combinations, check_value
from uaman_traj.build import make_reference
from uaman_traj.cache import reference_cache_dir
from uaman_traj.reference import Reference

__all__ = ['GAIN_LAWS', 'GAIN_REFERENCE_KEYS',
           'Config', 'ConfigError', 'actuator_from', 'gain_reference_from',
           'law_from', 'load_config', 'model_from', 'plant_from', 'reference_from', 'reference_length',
           'sensor_from']

SECTIONS = ('/**', 'plant', 'trajectory', 'controller', 'run', 'markers')
GAIN_LAWS = ('tvlqr', 'tvlqr_smc')
"""Laws whose gains are computed along the whole reference before the run."""
_SHARED_REFERENCE = ('model', 'model_parameters', 'allow_unphysical', 'dt', 'kind', 'q1_0', 'phi',
                     'waypoints', 'times')
GAIN_REFERENCE_KEYS = _SHARED_REFERENCE + ('law', 'horizon_extension', 'duration')
"""The controller keys that ``gain_reference_from`` depends on."""


class ConfigError(ValueError):
    """A config file is refused; the message names the file and the key."""


# -- the parts, from one node's resolved parameter values (a config section or
#    a node's ROS parameters): the offline runs and the nodes build them alike

def model_from(p: dict[str, Any]) -> Model:
    """The model of the shared keys, with ``model_error`` applied where given."""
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
    return Plant(model_from(p), integrator=p['integrator'], dt=p['dt'], friction=p['friction'],
                 state=list(p['initial_position']) + list(p['initial_velocity']))


def sensor_from(p: dict[str, Any]) -> Sensor | None:
    """The plant's measurement imperfections, or None when all are off."""
    s = Sensor(p['dt'], position_noise_std=p['position_noise_std'],
               velocity_filter=p['velocity_filter'], seed=p['noise_seed'])
    return s if s.active else None


def actuator_from(p: dict[str, Any]) -> Actuator | None:
    """The plant's actuator delay and saturation, or None when both are off."""
    a = Actuator(delay_steps=p['delay_steps'], torque_limit=p['actuator_torque_limit'])
    return a if a.active else None


UNBOUNDED_LENGTH = 10.0
"""Length (s) a reference is first sampled for when the run's duration is 0 (until stopped)."""


def reference_length(duration: float) -> float:
    """Length (s) of the reference for a run of ``duration`` s: 1 s more (a last torque's
    lookup, as offline), UNBOUNDED_LENGTH + 1 s for a run until stopped."""
    return (duration if duration > 0 else UNBOUNDED_LENGTH) + 1.0


def reference_from(p: dict[str, Any], *, duration: float) -> Reference:
    """The trajectory section's reference, sampled on [0, duration] (transfers from
    the plans kept in reference_cache_dir())."""
    return make_reference(model_from(p), kind=p['kind'], dt=p['dt'], duration=duration,
                          q1_0=p['q1_0'], phi=p['phi'], waypoints=p['waypoints'], times=p['times'],
                          cache_dir=reference_cache_dir())


def _gain_extension(law: str, kind: str, horizon_extension: float) -> float:
    # along the periodic orbit the Riccati horizon past the run follows the orbit itself
    return horizon_extension if law in GAIN_LAWS and kind == 'acrobot_orbit' else 0.0


def gain_reference_from(p: dict[str, Any]) -> Reference | None:
    """The controller's own copy of the streamed reference, for laws with gains (else None).

    Built from the controller's reference keys (GAIN_REFERENCE in params) on
    the nominal model (``model_error`` is the law's, not the reference's).
    """
    if p['law'] not in GAIN_LAWS:
        return None
    extension = _gain_extension(p['law'], p['kind'], p['horizon_extension'])
    duration = reference_length(p['duration']) + extension
    return reference_from(p | {'model_error': []}, duration=duration)


def law_from(p: dict[str, Any], reference: Reference | None = None, *,
             plant_integrator: str = 'euler') -> Law:
    """The controller section's law with its own keys (LAW_KEYS)."""
    return make_law(model_from(p), reference, law=p['law'], plant_integrator=plant_integrator,
                    **{k: p[k] for k in LAW_KEYS[p['law']]})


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
        """The node's model; the controller's with its ``model_error`` applied."""
        return model_from(getattr(self, node))

    def make_sensor(self) -> Sensor | None:
        return sensor_from(self.plant)

    def make_actuator(self) -> Actuator | None:
        return actuator_from(self.plant)

    def make_plant(self) -> Plant:
        return plant_from(self.plant)

    def make_reference(self) -> Reference:
        if 'reference' not in self._cache:
            p, c = self.trajectory, self.controller
            extra = _gain_extension(c['law'], p['kind'], c['horizon_extension'])
            self._cache['reference'] = reference_from(
                p, duration=reference_length(self.run['duration']) + extra)
        return self._cache['reference']

    def make_law(self, reference: Reference | None = None) -> Law:
        return law_from(self.controller, reference or self.make_reference(),
                        plant_integrator=self.plant['integrator'])

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {'plant': self.plant, 'trajectory': self.trajectory,
                'controller': self.controller, 'run': self.run}

    def with_overrides(self, node: str, **values: Any) -> 'Config':
        """A copy with some parameters of one node changed (validated)."""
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
    display = {p.name: p for p in SHARED + MARKERS}
    for key, value in sections.pop('markers', {}).items():
        if key not in display:
            raise ConfigError(f'{source}: markers: unknown parameter {key!r}; known: {sorted(display)}')
        try:
            check_value(display[key], value)
        except ParamError as exc:
            raise ConfigError(f'{source}: markers: {exc}') from None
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
        params = {p.name: p for p in table}
        given = {k: v for k, v in shared.items() if k in params} if node != 'run' else {}
        given.update(sections.get(node, {}))
        values: dict[str, Any] = {}
        for key, value in given.items():
            if key not in params:
                raise ConfigError(f'{source}: {node}: unknown parameter {key!r}; known: '
                                  f'{sorted(params)}')
            try:
                values[key] = check_value(params[key], value)
            except ParamError as exc:
                raise ConfigError(f'{source}: {node}: {exc}') from None
        for p in table:
            values.setdefault(p.name, list(p.default) if isinstance(p.default, list) else p.default)
        try:
            check_combinations(node, values)
        except ParamError as exc:
            raise ConfigError(f'{source}: {node}: {exc}') from None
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


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Read and validate a config file; errors name the file and the key.

    ``overrides``: ``SECTION.KEY=VALUE`` items (VALUE in YAML, e.g.
    ``controller.eta=2.0``, ``/**.dt=0.0005``) set before the validation, so
    they are checked as the file is.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read the config: {exc.strerror}') from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    raw = raw or {}
    if overrides and not isinstance(raw, dict):
        return resolve(raw, str(path))  # which names the problem
    for item in overrides:
        name, sep, value = item.partition('=')
        section, dot, key = name.rpartition('.')
        if not (sep and dot and section and key):
            raise ConfigError(f'--set {item!r}: expected SECTION.KEY=VALUE, e.g. controller.eta=2.0')
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f'--set {item!r}: the value is not YAML: {exc}') from None
        raw.setdefault(section, {'ros__parameters': {}}).setdefault('ros__parameters', {})[key] = parsed
    return resolve(raw, str(path) + ''.join(f' --set {o}' for o in overrides))
