"""A linter the gates need: a skip with the reason when it is missing, a failure in CI."""

import importlib.util
import os

import pytest


def require(module: str) -> None:
    """Skip, with the reason, when the linter ``module`` is not installed; in CI (CI=true) fail instead."""
    if importlib.util.find_spec(module) is not None:
        return
    why = f'{module} is not installed (requirements-test.txt names it)'
    if os.environ.get('CI', '').lower() == 'true':
        pytest.fail(f'{why}: CI must run every linter')
    pytest.skip(why)
