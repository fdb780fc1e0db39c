"""dmf-cpva sweep --workers N above the number of cases: one worker a case, and said so."""
import os

import pytest

from dmf_cpva_ros.paper.study import default_config_dir
from dmf_cpva_ros.sweep import run_sweep

CONFIG = os.path.join(default_config_dir(), 'driving_bifilar.yaml')

SPEC = f"""
name: few
config: {CONFIG}
rpm: 1500
duration: 0.8
settle: 0.4
set:
  absorbers[0].target_order: null
parameters:
  absorbers[0].order: [1.9, 2.0, 2.1]
"""


def test_a_local_cluster_starts_no_more_workers_than_cases(tmp_path, monkeypatch):
    """`--dask --workers 100` of a 12-case spec started a LocalCluster of 100 worker
    processes on a 2-core machine (a load average of 66, gigabytes of memory, minutes
    before the first case) to run 12 cases; the header said 100 workers."""
    distributed = pytest.importorskip('distributed')
    seen = {}

    class Started(Exception):
        pass

    def cluster(n_workers=None, **kw):
        seen['n'] = n_workers
        raise Started('stop here')

    monkeypatch.setattr(distributed, 'LocalCluster', cluster)
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SPEC)
    lines = []
    with pytest.raises(Exception) as got:  # noqa: B017 (the engine may wrap it)
        run_sweep(str(spec), str(tmp_path / 'out'), workers=100, dask=True,
                  progress=lines.append, plots=False)
    assert seen['n'] == 3, got.value
    assert lines[0].endswith('; Dask LocalCluster of 3 workers (one a case; --workers 100)')


def test_a_local_pool_header_names_the_workers_it_starts(tmp_path):
    """The local pool started one a case already, but the header said '100000 local worker
    process(es)'."""
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SPEC)
    lines = []
    _, results, _ = run_sweep(str(spec), str(tmp_path / 'out'), workers=100000,
                              progress=lines.append, plots=False)
    assert len(results) == 3 and not any(r['error'] for r in results)
    assert lines[0].endswith('; 3 local worker process(es) (one a case; --workers 100000)')


def test_dask_with_a_scheduler_is_refused_not_ignored(tmp_path, capsys):
    """`--dask --scheduler ADDRESS` ran on the scheduler, the --dask (a LocalCluster of this
    machine) dropped in silence, as --workers beside --scheduler had been."""
    from dmf_cpva_ros import cli
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SPEC)
    assert cli.main(['sweep', str(spec), '--out', str(tmp_path / 'out'), '--dask',
                     '--scheduler', 'tcp://127.0.0.1:1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['dmf-cpva: error: --dask with --scheduler tcp://127.0.0.1:1: --dask starts '
                   'a LocalCluster on this machine, --scheduler uses a running one; give one '
                   'of them'], err
    assert not (tmp_path / 'out').exists()
