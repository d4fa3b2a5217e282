"""Paper-style figures of one or several runs (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from uaman_tools.trace import Trace  # noqa: E402

__all__ = ['plot_traces']

_JOINTS = {'acrobot': ('q1 (passive)', 'q2 (actuated)'), 'planar': ('q_a (actuated)', 'q_u (passive)')}


def _marks(ax, traces: list[Trace]) -> None:
    for tr in traces:
        for t, _text in tr.events:
            ax.axvline(t, color='grey', lw=0.8, ls=':')
        if tr.divergence_time is not None:
            ax.axvline(tr.divergence_time, color='red', lw=0.8, ls='--')


def plot_traces(traces: list[Trace], out: str | Path, *, model: str = 'acrobot') -> list[Path]:
    """Write positions.png, errors.png and torque.png for the traces into out.

    Positions are drawn against the (first trace's) reference; parameter
    changes are dotted grey lines and divergence a dashed red line.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = _JOINTS.get(model, ('q1', 'q2'))
    files = []

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    for j, ax in enumerate(axes):
        ref = traces[0]
        ax.plot(ref.t, ref.q_r[:, j], 'k--', lw=1.2, label='reference')
        for tr in traces:
            ax.plot(tr.t, tr.q[:, j], lw=1.0, label=tr.label)
        ax.set_ylabel(f'{names[j]} (rad)')
        _marks(ax, traces)
        ax.grid(alpha=0.3)
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t (s)')
    fig.suptitle('Positions and references')
    fig.tight_layout()
    files.append(out / 'positions.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    for j, ax in enumerate(axes):
        for tr in traces:
            ax.plot(tr.t, tr.error[:, j], lw=1.0, label=tr.label)
        ax.set_ylabel(f'e{j + 1} (rad)')
        _marks(ax, traces)
        ax.grid(alpha=0.3)
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t (s)')
    fig.suptitle('Tracking errors e = q - q_r')
    fig.tight_layout()
    files.append(out / 'errors.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for tr in traces:
        ax.plot(tr.t, tr.u, lw=0.8, label=tr.label)
    ax.set_ylabel('u (N m)')
    ax.set_xlabel('t (s)')
    _marks(ax, traces)
    ax.grid(alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    ax.set_title('Control signal')
    fig.tight_layout()
    files.append(out / 'torque.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files
