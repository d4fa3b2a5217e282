"""The command line of ``uaman animate`` and of ``uaman simulate --animate``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uaman_bags import BagError
from uaman_bags.animate import (HOLD_LIMIT, AnimationError, animate, check_output, frame_indices, gif_fps,
                                trace_from_bag)
from uaman_sim.trace import Trace
from uaman_tools.options import finite

__all__ = ['add_arguments', 'add_simulate_arguments', 'animate_simulation', 'animation_target',
           'check_simulation_options', 'cmd_animate']

_positive = finite(expect='a number', must='a finite number > 0')
_hold = finite(expect='seconds', must=f'0 to {HOLD_LIMIT:g} s (a GIF frame lasts at most 655 s)',
               high=HOLD_LIMIT, closed=True)
"""--hold: 0 to HOLD_LIMIT s."""


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--speed', type=_positive, default=1.0,
                        help='playback speed: 1 real time (default), 0.1 ten times slower')
    parser.add_argument('--fps', type=_positive, default=30.0,
                        help='frames per second (default 30; a GIF plays 100/round(100/fps))')
    parser.add_argument('--lengths', type=_positive, nargs=2, metavar=('L1', 'L2'),
                        help='drawn link lengths (m); default 1 m each')
    parser.add_argument('--dpi', type=_positive, default=80.0, help='resolution: 80 gives 384 x 288 pixels')
    parser.add_argument('--hold', type=_hold, default=0.0,
                        help='keep the last frame this long (s) before the end or the loop (default 0)')
    parser.add_argument('--title', help="heading (default: the model and the run's label)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``uaman animate BAG --out FILE``; set func = cmd_animate."""
    parser.add_argument('bag', help="a run's bag: rosbag2 directory, .mcap or .db3")
    parser.add_argument('--out', required=True, help='FILE.gif (always) or FILE.mp4 (needs ffmpeg)')
    parser.add_argument('--config', help='config file for a bag that holds no configuration '
                        '(recorded with ros2 bag record)')
    _options(parser)
    parser.set_defaults(func=cmd_animate)


def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    """``--animate [FILE]`` and the animation options for ``uaman simulate``."""
    parser.add_argument('--animate', nargs='?', const='', metavar='FILE',
                        help='also write an animation of the run to FILE (.gif or .mp4; default '
                        'animation.gif in --out)')
    _options(parser)


def _write(trace: Trace, model: str, out: Path, args: argparse.Namespace) -> Path:
    t0 = time.monotonic()
    path = animate(trace, model_name=model, out=out, speed=args.speed, fps=args.fps,
                   lengths=args.lengths, dpi=args.dpi, hold=args.hold, title=args.title)
    fps = gif_fps(args.fps) if out.suffix == '.gif' else args.fps
    n = len(frame_indices(trace.t, fps=fps, speed=args.speed))
    print(f'wrote {path}: {n} frames at {fps:.4g} fps, {path.stat().st_size / 1024:.0f} kB, '
          f'rendered in {time.monotonic() - t0:.1f} s')
    return path


def cmd_animate(args: argparse.Namespace) -> int:
    """``uaman animate``: 0 when written, 2 (with the reason on stderr) when refused."""
    from uaman_config.config import ConfigError, load_config

    try:
        fallback = load_config(args.config) if args.config else None
        trace, cfg = trace_from_bag(args.bag, fallback=fallback)
        _write(trace, cfg.plant['model'], Path(args.out), args)
    except (BagError, ConfigError, AnimationError) as exc:
        print(f'uaman animate: error: {exc}', file=sys.stderr)
        return 2
    return 0


def animate_simulation(args: argparse.Namespace, trace: Trace, *, model: str, out: str | Path) -> Path | None:
    """Write the animation ``--animate`` asks for, after ``uaman simulate``.

    That is ``out``/animation.gif for a bare ``--animate``, or nothing without the option.
    """
    target = animation_target(args, out=out)
    return None if target is None else _write(trace, model, target, args)


def animation_target(args: argparse.Namespace, *, out: str | Path) -> Path | None:
    """Return the file ``--animate`` asks for: ``out``/animation.gif for a bare ``--animate``, else None."""
    target = getattr(args, 'animate', None)
    if target is None:
        return None
    return Path(target) if target else Path(out) / 'animation.gif'


def check_simulation_options(args: argparse.Namespace, *, model: str, out: str | Path) -> None:
    """Refuse ``uaman simulate``'s animation options (AnimationError) before the run writes anything."""
    target = animation_target(args, out=out)
    if target is not None:
        check_output(target, model_name=model, lengths=args.lengths, hold=args.hold)
