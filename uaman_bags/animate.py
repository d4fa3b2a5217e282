"""Animations of a run: the arm, the ghost of its reference, the time and the torque.

``animate`` draws a Trace (offline ``uaman simulate`` or a bag read by
``trace_from_bag``) with matplotlib: the arm (solid), the
reference configuration q_r of the same sample (translucent ghost), the
sample time and the torque on the actuated joint as a bar, with the geometry
of uaman_sim.kinematics (the one the ``markers`` node publishes). Frame i
shows the latest sample at or before t_0 + i speed / fps: real speed at
speed = 1, slowed down below 1, downsampled to the frame rate.

The static figure is drawn once and the moving artists are blitted onto it
per frame (FuncAnimation.save redraws the whole figure twice per frame,
about 0.17 s here). GIF is always available (Pillow, one palette of 64
colours for all frames, only the changed region of each frame stored, an
unchanged frame merged into the previous one's delay); its frame delays are
whole centiseconds, so
the frame rate is snapped to 100 / round(100 / fps) Hz (30 -> 33.3) to keep
the speed exact. MP4 needs ffmpeg on the PATH; without it ``animate``
refuses and suggests a GIF.

``add_arguments``/``cmd_animate`` are the ``uaman animate`` command and
``add_simulate_arguments``/``animate_simulation`` the ``--animate`` option
of ``uaman simulate``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uaman_sim.kinematics import PLANES, chain, link_lengths
from uaman_sim.model import MODELS
from uaman_sim.trace import Trace

if TYPE_CHECKING:
    from uaman_config.config import Config

__all__ = ['AnimationError', 'HOLD_LIMIT', 'SUFFIXES', 'animate', 'check_output', 'frame_indices', 'gif_fps',
           'mp4_available', 'trace_from_bag']

SUFFIXES = ('.gif', '.mp4')
HOLD_LIMIT = 600.0
"""Longest --hold (s): a GIF frame's delay is a 16-bit count of centiseconds (at most 655.35 s)."""


class AnimationError(ValueError):
    """An animation cannot be written; the message says why and what to do."""


def mp4_available() -> bool:
    """Whether matplotlib finds an MP4 writer (ffmpeg)."""
    from matplotlib import animation

    return bool(animation.writers.is_available('ffmpeg'))


def gif_fps(fps: float) -> float:
    """Return the frame rate a GIF can play exactly (Hz): delays are whole centiseconds, at least 2."""
    return 100.0 / max(2, round(100.0 / fps))


def frame_indices(t: np.ndarray, *, fps: float, speed: float) -> np.ndarray:
    """Sample index shown in each frame, shape (n_frames,).

    Frame i shows the latest sample at or before t[0] + i speed / fps (s),
    for every such time up to t[-1]: n_frames = floor((t[-1] - t[0]) fps /
    speed) + 1.
    """
    t = np.asarray(t, dtype=float)
    if fps <= 0 or speed <= 0 or not (math.isfinite(fps) and math.isfinite(speed)):
        raise AnimationError(f'fps and speed must be positive, got fps = {fps}, speed = {speed}')
    if t.size == 0:
        raise AnimationError('the run holds no samples')
    n = int(math.floor((t[-1] - t[0]) * fps / speed + 1e-9)) + 1
    times = t[0] + np.arange(n) * (speed / fps)
    return np.clip(np.searchsorted(t, times + 1e-12, side='right') - 1, 0, t.size - 1)


_ARM = '#1f77b4'
_GHOST = '#ff7f0e'
_NEGATIVE = '#d62728'
_PALETTE = 64  # colours of a GIF (one palette shared by all frames)


class _Scene:
    """The figure of one run and the artists that move; ``show(k)`` puts them at sample k."""

    def __init__(self, trace: Trace, *, model_name: str, lengths: tuple[float, float], dpi: float,
                 title: str | None, speed: float, fps: float, animated: bool) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.trace = trace
        self.pts = chain(trace.x[:, :2], model=model_name, lengths=lengths)       # (N, 3, 2)
        self.ghost = chain(trace.r[:, :2], model=model_name, lengths=lengths)
        self.u = np.asarray(trace.u, dtype=float)
        finite_u = np.abs(self.u[np.isfinite(self.u)])
        u_max = float(finite_u.max()) if finite_u.size and finite_u.max() > 0 else 1.0
        self.fig = fig = Figure(figsize=(4.8, 3.6), dpi=dpi)
        self.canvas = FigureCanvasAgg(fig)  # fig.canvas, with the blitting calls typed
        ax = fig.add_axes((0.12, 0.12, 0.66, 0.76))
        bar_ax = fig.add_axes((0.86, 0.12, 0.06, 0.76))
        lim = 1.1 * (lengths[0] + lengths[1])
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect('equal')
        ax.grid(alpha=0.25)
        a, b = PLANES[model_name]
        ax.set_xlabel(f'{a} (m)', fontsize=8)
        ax.set_ylabel(f'{b} (m)', fontsize=8)
        ax.tick_params(labelsize=7)
        ax.plot([0.0], [0.0], 's', color='k', ms=6)
        if title is None:
            title = model_name if trace.label in ('', model_name) else f'{model_name}: {trace.label}'
        ax.set_title(title, fontsize=9)
        # the legend from stand-ins, so the moving lines stay out of the static background
        ax.plot([], [], '-o', color=_GHOST, alpha=0.4, lw=5, ms=7, label='reference')
        ax.plot([], [], '-o', color=_ARM, lw=3, ms=5, mfc='0.15', mec='0.15', label='arm')
        ax.legend(loc='lower right', fontsize=7, framealpha=0.6)
        self.ghost_line, = ax.plot([], [], '-o', color=_GHOST, alpha=0.4, lw=5, ms=7, animated=animated)
        self.arm_line, = ax.plot([], [], '-o', color=_ARM, lw=3, ms=5, mfc='0.15', mec='0.15',
                                 animated=animated)
        self.clock = ax.text(0.02, 0.97, '', transform=ax.transAxes, va='top', fontsize=8,
                             family='monospace', animated=animated)
        self.bar = bar_ax.bar([0.0], [0.0], width=0.8, color=_ARM, animated=animated)[0]
        bar_ax.axhline(0.0, color='k', lw=0.6)
        bar_ax.set_xlim(-0.5, 0.5)
        bar_ax.set_ylim(-1.05 * u_max, 1.05 * u_max)
        bar_ax.set_xticks([])
        bar_ax.tick_params(labelsize=7)
        bar_ax.set_title(f'u{MODELS[model_name].actuated + 1} (N m)', fontsize=8)
        self.slow = '' if speed == 1.0 else f'  x{speed:g}'
        self.decimals = min(4, max(2, math.ceil(-math.log10(speed / fps)) + 1))

    @property
    def artists(self) -> tuple:
        return (self.ghost_line, self.arm_line, self.bar, self.clock)

    def show(self, k: int) -> None:
        self.arm_line.set_data(self.pts[k, :, 0], self.pts[k, :, 1])
        self.ghost_line.set_data(self.ghost[k, :, 0], self.ghost[k, :, 1])
        uk = float(self.u[k]) if math.isfinite(self.u[k]) else 0.0
        self.bar.set_height(uk)
        self.bar.set_color(_NEGATIVE if uk < 0 else _ARM)
        tr = self.trace
        text = f't = {tr.t[k]:.{self.decimals}f} s{self.slow}'
        if tr.divergence_time is not None and tr.t[k] >= tr.divergence_time - 1e-12:
            text += '\ndiverged'
        self.clock.set_text(text)


def _write_gif(scene: _Scene, frames: np.ndarray, out: Path, fps: float, hold: float,
               progress: Callable[[int, int], None] | None) -> None:
    """Draw the static figure once, blit the moving artists per frame, save with Pillow."""
    from PIL import Image

    canvas = scene.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(scene.fig.bbox)

    def render(k: int) -> Image.Image:
        canvas.restore_region(background)
        scene.show(k)
        for artist in scene.artists:
            scene.fig.draw_artist(artist)
        rgba = Image.frombuffer('RGBA', canvas.get_width_height(), canvas.buffer_rgba(), 'raw', 'RGBA', 0, 1)
        return rgba.convert('RGB')

    # one palette from the first and last frames and those of the extreme torques (both bar colours)
    u = np.where(np.isfinite(scene.u), scene.u, 0.0)
    keys = dict.fromkeys(int(k) for k in (frames[0], frames[-1], np.argmin(u), np.argmax(u)))
    picks = [render(k) for k in keys]
    strip = Image.new('RGB', (picks[0].width, picks[0].height * len(picks)))
    for j, im in enumerate(picks):
        strip.paste(im, (0, j * im.height))
    palette = strip.quantize(_PALETTE, method=Image.Quantize.MEDIANCUT)
    images = []
    for i, k in enumerate(frames):
        images.append(render(int(k)).quantize(palette=palette, dither=Image.Dither.NONE))
        if progress is not None:
            progress(i + 1, len(frames))
    durations = [int(round(1000.0 / fps))] * len(images)
    durations[-1] += int(round(100.0 * hold)) * 10
    images[0].save(out, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=True)


def _write_mp4(scene: _Scene, frames: np.ndarray, out: Path, fps: float, dpi: float, hold: float,
               progress: Callable[[int, int], None] | None) -> None:
    from matplotlib.animation import FFMpegWriter

    # the stubs say int; ffmpeg's -r takes a fractional rate
    writer = FFMpegWriter(fps=fps, codec='h264', bitrate=800)  # type: ignore[arg-type]
    with writer.saving(scene.fig, str(out), dpi):
        for i, k in enumerate(frames):
            scene.show(int(k))
            writer.grab_frame()
            if progress is not None:
                progress(i + 1, len(frames))
        for _ in range(int(round(hold * fps))):
            writer.grab_frame()


def check_output(out: Path, *, model_name: str, lengths: Sequence[float] | None,
                 hold: float) -> tuple[float, float]:
    """Refuse (AnimationError) what ``animate`` would refuse, before anything is run or written.

    Returns the drawn link lengths (m).
    """
    if out.suffix not in SUFFIXES:
        raise AnimationError(f'{out}: write a .gif or an .mp4 file')
    if model_name not in MODELS:
        raise AnimationError(f'unknown model {model_name!r}; choose one of {sorted(MODELS)}')
    try:
        drawn = link_lengths(model_name, lengths=lengths)
    except ValueError as exc:
        raise AnimationError(str(exc)) from None
    if out.suffix == '.mp4' and not mp4_available():
        raise AnimationError(f'{out}: no MP4 writer on this machine (matplotlib finds no ffmpeg); '
                             f'write a GIF instead: {out.with_suffix(".gif")}')
    if not (math.isfinite(hold) and 0.0 <= hold <= HOLD_LIMIT):
        raise AnimationError(f'hold must be 0 to {HOLD_LIMIT:g} s, got {hold}')
    return drawn


def animate(trace: Trace, *, model_name: str, out: str | Path, speed: float = 1.0, fps: float = 30.0,
            lengths: Sequence[float] | None = None, dpi: float = 80.0, title: str | None = None,
            hold: float = 0.0, progress: Callable[[int, int], None] | None = None) -> Path:
    """Write an animation of a run to ``out`` (.gif or .mp4) and return its path.

    Args:
        trace: the run; t (s, shape (N,)), x (N, 4) (q drawn), r (N, 6)
            (q_r drawn as the ghost; NaN rows: no ghost), u (N m, shape (N,)).
        model_name: ``acrobot`` or ``planar`` (plane and angle conventions).
        out: the file; its suffix chooses the writer.
        speed: playback speed (1: real time, 0.1: ten times slower).
        fps: frames per second of the file (GIF: snapped, see ``gif_fps``).
        lengths: drawn (l1, l2) (m); None: uaman_sim.kinematics' default.
        dpi: the figure is 4.8 x 3.6 in, so 80 dpi gives 384 x 288 pixels.
        title: heading; default the model and the trace's label.
        hold: the last frame stays this long (s) before the file ends (or a GIF loops).
        progress: called as progress(frame, n_frames) while rendering.
    """
    out = Path(out)
    lengths = check_output(out, model_name=model_name, lengths=lengths, hold=hold)
    if out.suffix == '.gif':
        fps = gif_fps(fps)
    frames = frame_indices(trace.t, fps=fps, speed=speed)
    scene = _Scene(trace, model_name=model_name, lengths=lengths, dpi=dpi, title=title, speed=speed,
                   fps=fps, animated=out.suffix == '.gif')
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == '.gif':
        _write_gif(scene, frames, out, fps, hold, progress)
    else:
        _write_mp4(scene, frames, out, fps, dpi, hold, progress)
    return out


# -- bags ---------------------------------------------------------------------------

def trace_from_bag(path: str | Path, *, fallback: Config | None = None) -> tuple[Trace, Config]:
    """Read a recorded run as a Trace (as ``uaman analyze`` reads it) and the run's Config.

    Needs the ``state`` and ``reference`` topics and at least one reference
    sample with the stamp of a state (uaman_bags.BagError otherwise).
    The Config is the one recorded in the bag, else ``fallback`` (a config
    file). The trace follows uaman_bags.analyze.trace_of: one sample per
    state stamp, u_k the torque the plant applied over step k, ending where
    the run's divergence rule stops an offline run.
    """
    from uaman_bags.analyze import config_of, trace_of
    from uaman_bags.layout import BagError
    from uaman_bags.reader import read_bag

    rec = read_bag(path)
    missing = [name for name in ('state', 'reference')
               if name not in rec.streams or len(rec.streams[name]) == 0]
    if missing:
        raise BagError(f"{path}: no {' and no '.join(missing)} messages; an animation needs the state and "
                       f"the reference topics (the bag holds {', '.join(sorted(rec.counts)) or 'nothing'})")
    cfg = config_of(rec, fallback=fallback)
    trace, _, _ = trace_of(rec, cfg, label=f"{rec.name} ({cfg.controller['law']})")
    if not np.isfinite(trace.r[:, :2]).all(axis=1).any():
        raise BagError(f'{path}: no reference sample has the stamp of a state (dt = {cfg.plant["dt"]} s); '
                       'there is no reference to draw')
    return trace, cfg
