"""`hil bench` on a Dask distributed cluster (a LocalCluster of two worker processes on
127.0.0.1, no dashboard) gives the same cells as the local run. Slow: real simulations."""
import distributed
import pytest

from hil.bench.grid import PushCell
from hil.bench.push_cell import PushOptions
from hil.bench.push_sweep import run_push_sweep

CELLS = [PushCell("forward", "single", 0.5, "velocity"), PushCell("forward", "double", 0.5, "velocity")]
OPTS = PushOptions(seeds=1, noise_scale=1.0, resolution_ns=8.0, start_ns=32.0, steps=6)


def _measured(doc):
    return {k: {f: v for f, v in c.items() if f != "wall_s"} for k, c in doc["cells"].items()}


@pytest.mark.timeout(900)   # real simulations on a shared 2-core machine
def test_cluster_equals_local(tmp_path):
    local, _ = run_push_sweep(CELLS, OPTS, tmp_path / "local.json", jobs=1, progress=False, echo=lambda s: None)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                                  host="127.0.0.1") as cluster, distributed.Client(cluster) as client:
        remote, rows = run_push_sweep(CELLS, OPTS, tmp_path / "dask.json", cluster=client, progress=False,
                                      echo=lambda s: None)
    assert set(remote["cells"]) == {c.key for c in CELLS}
    assert _measured(remote) == _measured(local)
    assert all(r["runs"] >= 2 for r in rows)
