"""The habits of a maintained ROS 2 Python package: pep257 docstrings, types on every package."""

import subprocess
import sys
from pathlib import Path

import pytest
from support.linters import require

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent.name for p in ROOT.glob('uaman_*/__init__.py'))

pytestmark = pytest.mark.linter


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True, text=True)


def test_docstrings_follow_pep257():
    """Docstrings follow PEP 257 (pydocstyle) in the packages and test/; public ones must exist.

    As ament_pep257 leaves out, missing docstrings of modules, packages,
    magic methods, nested classes and __init__ are not errors (D100,
    D104-D107); D101, D102 and D103 are, so every test function has one.
    ``--match`` takes the test_*.py files too (pydocstyle's default leaves
    them out).
    """
    require('pydocstyle')
    res = _run('pydocstyle', '--convention=pep257', '--add-ignore=D100,D104,D105,D106,D107',
               '--add-select=D101,D102,D103', r'--match=.*\.py', *PACKAGES, 'test')
    assert res.returncode == 0, res.stdout + res.stderr


def test_every_package_type_checks():
    """Every package passes mypy with mypy.ini (strict on the ROS-free layers; listed modules excepted)."""
    require('mypy')
    res = _run('mypy', '--no-error-summary', *PACKAGES)
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_missing_linter_fails_in_ci_and_skips_elsewhere(monkeypatch):
    """CI=true turns the skip of a missing linter into a failure."""
    monkeypatch.setenv('CI', 'true')
    with pytest.raises(pytest.fail.Exception, match='CI must run every linter'):
        require('no_such_linter_here')
    monkeypatch.delenv('CI')
    with pytest.raises(pytest.skip.Exception, match='no_such_linter_here is not installed'):
        require('no_such_linter_here')
    require('pytest')  # installed: nothing happens
