"""Study files for the tests of `uaman study`, `uaman basin` and their engines."""

from __future__ import annotations

from pathlib import Path

import yaml

__all__ = ['BASE', 'PAPER', 'study_file']

BASE = Path(__file__).resolve().parents[2] / 'config' / 'acrobot_tvlqr.yaml'
PAPER = {'law': 'paper', 'gamma': 30.0, 'alpha': 15.0, 'eta': 1.0}  # the paper's gains (Fig. 3)


def study_file(tmp_path: Path, *, duration: float, after: float, threshold: float,
               base: str | Path = BASE, **sections) -> Path:
    """Write study.yaml (convergence window 0.5 s, base: the Acrobot's tvlqr config); return its path.

    ``sections``: laws, scenarios, basin and any other key of a study file, as written.
    """
    data = {'base': str(base), 'duration': duration, 'after': after,
            'convergence': {'threshold': threshold, 'window': 0.5}, **sections}
    f = tmp_path / 'study.yaml'
    f.write_text(yaml.safe_dump(data))
    return f
