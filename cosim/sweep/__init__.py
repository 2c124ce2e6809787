"""Parameter sweeps on Dask: many co-simulations of one scenario, one row of results per run.

``cosim sweep SPEC.toml`` expands a sweep specification into runs (:mod:`~cosim.sweep.spec`,
:mod:`~cosim.sweep.plan`), runs them on a local or an existing Dask cluster
(:mod:`~cosim.sweep.cluster`, :mod:`~cosim.sweep.worker`, :mod:`~cosim.sweep.driver`) and writes
``results.csv`` as they finish (:mod:`~cosim.sweep.results`); ``cosim sweep-plot DIR`` draws the
trade-off (:mod:`~cosim.sweep.plot`). The specification's format, the results table, how the FMUs
reach the workers and what the workers need: docs/sweeps.md. Dask tasks refer to the functions
of :mod:`~cosim.sweep.worker` by name, so workers need this project installed.
"""

from __future__ import annotations

from .cluster import SweepRunError, local_security
from .driver import SweepResult, SweepStart, run_sweep
from .plan import FmuBundle, Run, SweepPlan, cell, format_plan, make_bundle, prepare
from .results import LOGS_DIR, MANIFEST_FILE, RESULTS_FILE, STATUS_FAILED, STATUS_OK, ResultsTable, read_results
from .spec import Axis, SweepError, SweepSpec, builtin_sweeps, load_spec, spec_from_dict
from .worker import cache_root, describe_error, execute_run, materialize, warm_up, worker_info

__all__ = [
    "LOGS_DIR",
    "MANIFEST_FILE",
    "RESULTS_FILE",
    "STATUS_FAILED",
    "STATUS_OK",
    "Axis",
    "FmuBundle",
    "ResultsTable",
    "Run",
    "SweepError",
    "SweepPlan",
    "SweepResult",
    "SweepRunError",
    "SweepSpec",
    "SweepStart",
    "builtin_sweeps",
    "cache_root",
    "cell",
    "describe_error",
    "execute_run",
    "format_plan",
    "load_spec",
    "local_security",
    "make_bundle",
    "materialize",
    "prepare",
    "read_results",
    "run_sweep",
    "spec_from_dict",
    "warm_up",
    "worker_info",
]
