"""The habits of a maintained ROS 2 Python package: pep257 docstrings, types on the ROS-free layers."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent.name for p in ROOT.glob('uaman_*/__init__.py'))
ROS_FREE = ['uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config']

pytestmark = pytest.mark.linter


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True, text=True)


def test_docstrings_follow_pep257():
    """pydocstyle's PEP 257 convention; public classes and functions must have a docstring.

    As ament_pep257 leaves out, missing docstrings of modules, methods,
    packages, magic methods, nested classes and __init__ are not errors
    (D100, D102, D104-D107); D101 and D103 are.
    """
    pytest.importorskip('pydocstyle')
    res = _run('pydocstyle', '--convention=pep257', '--add-ignore=D100,D102,D104,D105,D106,D107',
               '--add-select=D101,D103', *PACKAGES)
    assert res.returncode == 0, res.stdout + res.stderr


def test_the_ros_free_layers_type_check():
    """mypy on the mathematics and the configuration; their public functions are typed."""
    pytest.importorskip('mypy')
    res = _run('mypy', '--ignore-missing-imports', '--no-error-summary', *ROS_FREE)
    assert res.returncode == 0, res.stdout + res.stderr
