"""Paper-style figures of one or several runs (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from uaman_sim.trace import Trace  # noqa: E402

__all__ = ['plot_timing', 'plot_traces']

_JOINTS = {'acrobot': ('q1 (passive)', 'q2 (actuated)'), 'planar': ('q_a (actuated)', 'q_u (passive)')}


def _marks(ax, traces: list[Trace], *, text: bool = False) -> None:
    """Parameter changes (dotted grey, labelled when ``text``) and divergence (dashed red)."""
    for tr in traces:
        for t, label in tr.events:
            ax.axvline(t, color='grey', lw=0.8, ls=':')
            if text:
                ax.annotate(label, (t, 1.0), xycoords=('data', 'axes fraction'), xytext=(2, -2),
                            textcoords='offset points', rotation=90, fontsize=6, color='dimgrey',
                            va='top', ha='left')
        if tr.divergence_time is not None:
            ax.axvline(tr.divergence_time, color='red', lw=0.8, ls='--')


def _distinct_references(traces: list[Trace]) -> list[int]:
    """Return the indices of the traces whose references to draw: the longest of each distinct reference.

    Two traces share a reference when their q_r agree (1e-9 rad) on the
    samples both hold, so a run that diverged early does not hide the
    reference of a longer one.
    """
    kept: list[int] = []
    for i in sorted(range(len(traces)), key=lambda i: -traces[i].t.size):
        tr = traces[i]
        if not any(_same_reference(traces[k], tr) for k in kept):
            kept.append(i)
    return sorted(kept)


def _same_reference(a: Trace, b: Trace) -> bool:
    n = min(a.t.size, b.t.size)
    return bool(np.allclose(a.t[:n], b.t[:n], rtol=0, atol=1e-9)
                and np.allclose(a.q_r[:n], b.q_r[:n], rtol=0, atol=1e-9))


def _per_joint(traces: list[Trace], path: Path, title: str, series, ylabels: list[str], *,
               reference=None) -> Path:
    """One panel per joint: series(trace, j) of every trace against t."""
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    for j, ax in enumerate(axes):
        if reference is not None:
            reference(ax, j)
        for i, tr in enumerate(traces):
            ax.plot(tr.t, series(tr, j), lw=1.0, color=f'C{i}', label=tr.label)
        ax.set_ylabel(ylabels[j])
        _marks(ax, traces, text=j == 0)
        ax.grid(alpha=0.3)
    axes[0].legend(loc='best', fontsize=8)
    axes[-1].set_xlabel('t (s)')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_traces(traces: list[Trace], out: str | Path, *, model: str = 'acrobot') -> list[Path]:
    """Write positions.png, errors.png and torque.png for the traces into out.

    Positions are drawn against the references (dashed: black when the
    traces share one reference, else each in its trace's colour); parameter
    changes are dotted grey lines and divergence a dashed red line.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = _JOINTS.get(model, ('q1', 'q2'))
    files = []

    refs = _distinct_references(traces)

    def reference(ax, j: int) -> None:
        for i in refs:
            tr = traces[i]
            shared = len(refs) == 1
            ax.plot(tr.t, tr.q_r[:, j], '--', color='k' if shared else f'C{i}', lw=1.2,
                    label='reference' if shared else f'reference ({tr.label})')

    files.append(_per_joint(
        traces, out / 'positions.png', 'Positions and references',
        lambda tr, j: tr.q[:, j], [f'{n} (rad)' for n in names], reference=reference))
    files.append(_per_joint(
        traces, out / 'errors.png', 'Tracking errors e = q - q_r',
        lambda tr, j: tr.error[:, j], [f'e{j + 1} (rad)' for j in range(2)]))

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for tr in traces:
        ax.plot(tr.t, tr.u, lw=0.8, label=tr.label)
    ax.set_ylabel('u (N m)')
    ax.set_xlabel('t (s)')
    _marks(ax, traces, text=True)
    ax.grid(alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    ax.set_title('Control signal')
    fig.tight_layout()
    files.append(out / 'torque.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files


def plot_timing(latencies: list[tuple[str, np.ndarray]], out: str | Path) -> Path:
    """timing.png: distribution of the state-to-torque latency (ms) of each run."""
    out = Path(out)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    drawn = False
    for label, lat in latencies:
        lat = np.asarray(lat, dtype=float)
        lat = lat[np.isfinite(lat) & (lat > 0)]
        if lat.size:
            ax.hist(lat, bins=np.logspace(np.log10(lat.min()), np.log10(lat.max()) + 1e-9, 60).tolist(),
                    histtype='step', label=f'{label} (p50 {np.percentile(lat, 50):.2f} ms)')
            drawn = True
    ax.set_xscale('log')
    ax.set_xlabel('state-to-torque latency, receive times at the recorder (ms)')
    ax.set_ylabel('steps')
    if drawn:
        ax.legend(loc='best', fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title('Loop timing')
    fig.tight_layout()
    path = out / 'timing.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
