"""`hil bench`: sweeps of direct-mode scenarios over a grid of cells, run in parallel
(local processes or a Dask cluster), resumable from their results file.

A sweep is a list of cells (`grid`), a function that runs one cell in a worker
(`push_cell.run_push_cell`), the executor that maps it (`executor`), the results file
(`results_file`) and the tables and figures made from it (`tables`, `heatmap`). The
physical reference, the LIP capturability bounds, is `capturability`.
"""
