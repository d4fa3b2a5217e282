"""Style check, as ament_flake8 does in a ROS workspace (config in setup.cfg)."""

import subprocess
import sys
from pathlib import Path

import pytest
from support.linters import require

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.linter
def test_flake8():
    """flake8 over the packages, test/, bench/, launch/, examples/ and setup.py (setup.cfg: max line 110)."""
    require('flake8')
    packages = [p.parent.name for p in sorted(ROOT.glob('uaman_*/__init__.py'))]
    dirs = packages + ['test', 'bench', 'launch', 'examples', 'setup.py']
    res = subprocess.run([sys.executable, '-m', 'flake8', *[d for d in dirs if (ROOT / d).exists()]],
                         cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
