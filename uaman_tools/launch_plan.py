"""What ``ros2 launch uaman uaman.launch.py`` starts: the nodes of ``uaman run`` with its parameters.

Kept out of the launch file (which needs the ``launch`` packages of a ROS 2
installation) so that it is tested here: the launch file maps each NodeSpec
to a launch_ros Node.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from uaman_config.config import load_config
from uaman_tools import runner

__all__ = ['STOP_ORDER', 'NodeSpec', 'launch_plan', 'stop_chain']

STOP_ORDER = runner.STOP_ORDER + ('markers', 'view', 'recorder')
"""As ``uaman run`` stops its nodes: the recorder last, so the bag holds what the others sent."""


@dataclass(frozen=True)
class NodeSpec:
    """One node to launch: its executable, node name and parameter files."""

    executable: str
    name: str
    parameters: tuple[str, ...]


def _only(only: str) -> list[str] | None:
    names = [n.strip() for n in only.split(',') if n.strip()]
    return None if not names or names == ['all'] else names


def launch_plan(*, config: str | Path, mode: str = 'lockstep', only: str = '', record: bool = True,
                bag: str = '', storage: str = 'mcap', out: str = '',
                markers: bool = False, priority: int | None = None,
                controller: str = '', view: int | None = None) -> tuple[list[NodeSpec], Path]:
    """Return the nodes to launch for a config, and the run directory.

    The parameter file is ``uaman run``'s (runner.prepare, written to
    out/params.yaml; default out: runs/<config>-<time>-launch): the plant
    runs the config's run duration, the recorder gets the run section and
    the config's name, and the plant waits for the recorder when one runs.
    ``only``: comma-separated subset of plant, trajectory, controller,
    recorder ('' or 'all': every node). ``markers`` adds the markers node on
    the config file itself. ``priority``: SCHED_FIFO priority of the nodes in
    realtime (None: the config's, default 50; 0: off), as ``uaman run --priority``.
    ``controller``: the node name of an external controller (``uaman run --controller``),
    started by the user; uaman's controller is then not launched. ``view``: add
    the view node serving on this port (out/view.yaml, as ``uaman run --view``; a port in use is
    refused here, ValueError).
    """
    cfg = load_config(config)
    if view is not None:
        runner.check_view_port(view)
    stamp = time.strftime('%Y%m%d-%H%M%S')
    run_dir = Path(out) if out else Path('runs') / f'{Path(config).stem}-{stamp}-launch'
    plan = runner.prepare(cfg, out=run_dir, mode=mode, record=record, bag=Path(bag) if bag else None,
                          storage=storage, only=_only(only), priority=priority,
                          controller=controller or None, external=bool(controller))
    specs = [NodeSpec(executable=n, name=n, parameters=(str(plan.params),)) for n in plan.names]
    if markers:
        specs.append(NodeSpec(executable='markers', name='markers', parameters=(str(config),)))
    if view is not None:
        params = runner.view_parameters(cfg, run_dir / 'view.yaml', port=view,
                                        controller=controller or 'controller')
        specs.insert(0, NodeSpec(executable='view', name='view', parameters=(str(params),)))
    return specs, run_dir


def stop_chain(names: Sequence[str]) -> list[tuple[str, str | None]]:
    """(node, next): when ``node`` exits, stop ``next`` with SIGINT (None: shut the launch down).

    The nodes present, in STOP_ORDER: the plant finishing its duration stops
    the controller, which stops the trajectory, ..., the recorder last; the
    launch ends when the recorder has closed the bag.
    """
    order = [n for n in STOP_ORDER if n in names]
    return [(n, order[i + 1] if i + 1 < len(order) else None) for i, n in enumerate(order)]
