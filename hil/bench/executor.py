"""Runs the cells of a sweep: in this process (jobs 1), over local processes
(concurrent.futures.ProcessPoolExecutor) or on a Dask distributed cluster
(`distributed.Client(address)`; its workers need only the project installed). Results
come back as each cell finishes, in any order; the caller orders them by key.

`fn(cell, options)` must be a module-level function (it is pickled by reference).
"""
from __future__ import annotations

import re
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterable, Iterator

CLUSTER_RE = re.compile(r"^tcp://[A-Za-z0-9.\-\[\]:]+:\d{1,5}$")


def check_cluster_address(address: str) -> str:
    if not CLUSTER_RE.match(address):
        raise ValueError(f"--cluster must look like tcp://HOST:PORT, got {address!r}")
    return address


def run_cells(fn: Callable, cells: Iterable, options, jobs: int = 1, cluster=None) -> Iterator[tuple]:
    """Yield (cell, result) as cells finish. `cluster`: a scheduler address
    (tcp://HOST:PORT) or a distributed.Client."""
    cells = list(cells)
    if not cells:
        return
    if cluster is not None:
        yield from _run_dask(fn, cells, options, cluster)
    elif jobs <= 1:
        for c in cells:
            yield c, fn(c, options)
    else:
        ex = ProcessPoolExecutor(max_workers=min(jobs, len(cells)))
        try:
            futs = {ex.submit(fn, c, options): c for c in cells}
            for f in as_completed(futs):
                yield futs[f], f.result()
        finally:
            # interrupted (Ctrl-C, a failed cell): the cells not started are dropped, not run
            ex.shutdown(wait=True, cancel_futures=True)


def _run_dask(fn: Callable, cells: list, options, cluster) -> Iterator[tuple]:
    from distributed import Client
    from distributed import as_completed as dask_completed
    own = not isinstance(cluster, Client)
    client = Client(check_cluster_address(cluster)) if own else cluster
    futs: dict = {}
    try:
        futs = {client.submit(fn, c, options, pure=False): c for c in cells}
        for f in dask_completed(list(futs)):
            yield futs[f], f.result()
    finally:
        client.cancel([f for f in futs if not f.done()])
        if own:
            client.close()


def run_resumable(fn: Callable, cells: list, options, doc: dict, out, *, jobs: int = 1, cluster=None,
                  progress: bool = True, echo=print, unit: str = "cell",
                  line_of: Callable[[object, dict], str | None] = lambda cell, res: None) -> None:
    """Run the cells not yet in ``doc["cells"]`` (a results file resumed), saving ``doc``
    to ``out`` (hil.bench.results_file) after each; a tqdm bar over them, and each
    ``line_of(cell, result)`` that is not None printed as it finishes."""
    from hil.bench import results_file
    todo = [c for c in cells if c.key not in doc["cells"]]
    if len(todo) < len(cells):
        echo(f"resuming {out}: {len(cells) - len(todo)} of {len(cells)} {unit}s done")
    bar = None
    if progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit=unit, file=sys.stderr, dynamic_ncols=True)
    try:
        for cell, res in run_cells(fn, todo, options, jobs=jobs, cluster=cluster):
            doc["cells"][cell.key] = res
            if out is not None:
                results_file.save(out, doc)
            if bar is not None:
                bar.update(1)
            line = line_of(cell, res)
            if line is not None:
                if bar is not None:
                    bar.write(line, file=sys.stdout)
                else:
                    echo(line)
    finally:
        if bar is not None:
            bar.close()
