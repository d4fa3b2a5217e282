"""Study and basin chunks on Dask (a LocalCluster of 2 worker processes) give the in-process results."""

import pytest

from support.studies import PAPER, study_file
from uaman_studies.basin import basin_map
from uaman_studies.study import load_study, run_study

pytest.importorskip('dask.distributed')


def _study(tmp_path):
    return load_study(study_file(
        tmp_path, duration=1.5, after=1.0, threshold=0.05,
        laws={'paper': PAPER, 'tvlqr_smc': {'law': 'tvlqr_smc', 'smc_eta': 0.05}},
        scenarios={'nominal': {}, 'noise': {'plant': {'position_noise_std': 0.001, 'noise_seed': 3}}},
        basin={'direction': [1.0, 2.0], 'max': 0.4, 'tolerance': 0.2, 'duration': 1.5}))


def _strip(v):
    if isinstance(v, dict):
        return {k: _strip(x) for k, x in v.items() if k not in ('wall_s', 'ran_on')}
    if isinstance(v, list):
        return [_strip(x) for x in v]
    return v


def test_study_on_a_local_cluster_equals_the_process_pool(tmp_path):
    """Study on a local cluster equals the process pool."""
    study = _study(tmp_path)
    here = run_study(study, tmp_path / 'here', scheduler='processes', workers=2, progress=False)
    dask = run_study(study, tmp_path / 'dask', scheduler='local', workers=2, progress=False)
    assert dask['ran_on'].startswith('Dask LocalCluster of 2 workers')
    assert _strip(dask['cases']) == _strip(here['cases']) and len(here['cases']) == 4
    assert _strip(dask['basin']) == _strip(here['basin'])


def test_basin_on_a_local_cluster_equals_in_process(tmp_path):
    """Basin on a local cluster equals in process."""
    study = _study(tmp_path)
    kw = dict(grid=(5, 4), span=(0.3, 0.6), duration=1.0, chunk=7, progress=False,
              cache_dir=tmp_path / 'gains')
    here = basin_map(study, scheduler='processes', workers=1, **kw)
    dask = basin_map(study, scheduler='local', workers=2, **kw)
    assert dask['chunks'] == 6 and dask['ran_on'].startswith('Dask')
    assert _strip(dask) == _strip(here)


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path):
    """An unreachable scheduler is a clear error."""
    study = _study(tmp_path)
    with pytest.raises(RuntimeError, match='cannot reach the Dask scheduler'):
        basin_map(study, grid=(2, 2), duration=0.1, scheduler='tcp://127.0.0.1:9', progress=False)
