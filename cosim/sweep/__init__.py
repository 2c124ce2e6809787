"""Parameter sweeps on Dask: many co-simulations of one scenario, one row of results per run.

``cosim sweep SPEC.toml`` expands a sweep specification into runs, co-simulates them on Dask's
distributed scheduler (a local cluster of worker processes, or an existing cluster) and writes
``results.csv`` as the runs finish. ``cosim sweep-plot DIR`` draws the trade-off
(:mod:`cosim.sweep.plot`).

Command line
------------
::

    cosim sweep SPEC.toml [--out DIR] [--workers N] [--scheduler ADDRESS] [--logs]
                          [--resume] [--force] [--strict] [--fmu-dir DIR] [--dry-run]
    cosim sweep-plot DIR [--out FILE.png] [--color PARAM]

``--dry-run`` checks the spec and every run's values and prints the plan (the runs with their
values, the columns of results.csv) without starting Dask (:func:`format_plan`).

SPEC is a sweep file or a built-in sweep name (``mu_rho``, in ``cosim/scenario/sweeps/``); DIR defaults
to ``logs/<name>-sweep``. Without ``--scheduler`` a local cluster of ``N`` worker processes
(default: the number of cores), one thread each, bound to 127.0.0.1, is started and stopped;
with it, the runs go to an existing cluster. A progress bar shows runs done, failed and the time
left; the Dask dashboard's address is printed when there is one (bokeh installed). Exit codes:
0 the sweep ran (failed runs are rows of the table, not a failure of the sweep; ``--strict``
makes any failed run exit 1); 1 the sweep failed (no scheduler, workers without this project,
FMUs that do not build, or every run failed, counting the ok rows a ``--resume`` kept); 2 bad
input (every problem of the spec listed, also every value a run would be refused for:
:mod:`cosim.scenario.validate`); 3 Dask is not installed (the ``sweep`` extra, :mod:`cosim.util.extras`);
130 interrupted (the finished rows are kept; ``--resume`` continues).

Specification (TOML)
--------------------
::

    name = "mu_rho"                # optional, default: the file's stem (default output folder)
    description = "..."            # optional
    scenario = "paper"             # a built-in scenario name, or a scenario/.ssd/.ssp file
                                   # (relative to the spec's folder)
    stop_time = 20.0               # optional override [s]

    [parameters]                   # optional: fixed overrides for every run
    "attitude.gain_rule" = "paper"

    [grid]                         # every combination of these lists
    "posture.mu_x" = [1.0, 2.0, 5.0]
    "attitude.rho" = [0.1, 0.2]
    "posture.mu_y,posture.mu_z" = [1.0, 2.0]   # tied: one value sets both (one column)

    [random]                       # optional: n seeded draws, uniform in [low, high]
    n = 10
    seed = 1                       # default 0
    "plant.wind_speed" = [0.0, 5.0]

A key names one ``instance.variable``; setting ``posture.mu_x`` alone means that parameter alone.
A key listing several names separated by commas (*tied parameters*) sets all of them to the same
value; its column in ``results.csv`` is the key as written. Random draws are uniform in
``[low, high]``: real numbers for Real variables, integers (both ends included) for Integer
variables (seeds of a disturbance model, say); they come from
``numpy.random.default_rng(seed)``, draw by draw, key by key in the order written, so the same
spec always gives the same runs. With both tables, every grid point is combined with each of the
``n`` draws (the same draws for every grid point: grid points are compared under the same
disturbances); runs are numbered grid point by grid point, the last grid key varying fastest.

Every name and value is checked against the FMUs' model descriptions before anything is run,
and every problem is reported at once (:class:`SweepError`). Values are converted to each
variable's FMI type; a run is exactly ``cosim run SCENARIO --stop-time T --set NAME=VALUE ...``
with the fixed parameters and the run's values as ``--set`` strings (floats as ``repr``, which
round-trips exactly).

Results
-------
``DIR/results.csv`` (**contract**): one row per run, with ``run_id`` (index in the expanded spec
and a hash of everything that defines the run: the scenario's effective parameters, stop time,
coupling and step sizes), a column per varied parameter (named as in the spec), ``status``
(``ok`` or ``failed``), ``error`` (for a failed run: the FMU's own message, naming the
parameter), a column per summary metric (named as in the ``metrics`` of ``cosim run --json``),
then ``wall_s`` (the run's wall time), ``worker`` (host:pid) and, with ``--logs``, ``log``.
Rows are appended and flushed as runs finish, so an interrupted sweep keeps every finished run;
``--resume`` keeps the ``ok`` rows, drops the failed ones and runs everything else again. A
finished sweep rewrites the file in run order. ``DIR/sweep.json`` records the spec, the runs'
``--set`` strings and the FMUs' digest. With ``--logs`` each run's MCAP log is
``DIR/logs/<run_id>.mcap`` (failed runs too: finished, holding everything up to the failure).

How the FMUs reach the workers
------------------------------
The driver builds the FMUs once (:func:`build_fmu.build`) and packs the system it resolved (the
.ssd as the master reads it, and every FMU file, about 3 MB for the quadcopter) into an
:class:`FmuBundle`. The bundle is shipped **through Dask** (``Client.scatter(...,
broadcast=True)``: each worker receives it once, as data, and every run task depends on it), and
each worker writes it to a per-host cache folder keyed by the bundle's SHA-256
(``$TMPDIR/cosim-sweep-fmus-<uid>/<digest>/``, atomically), so that the worker processes of one
host share one copy and each process loads every FMU library once. No shared filesystem is
needed, workers never build FMUs, and a rebuilt FMU is a new bundle (never a stale cache). Before
the runs, one warm-up task per worker instantiates and initializes the system once (the
pythonfmu slaves import numpy, scipy and python-control in the worker's interpreter), so that the
first run of a worker costs what the others cost. With ``--logs`` on an existing cluster the
MCAP files come back to the driver as task results; on the local cluster the workers write them
into ``DIR/logs`` directly.

What the workers need
---------------------
This project installed (``pip install quadcopter-cosim``, the same version as the driver: the
master runs on the workers; this brings fmpy, pythonfmu 0.7, python-control, numpy and scipy,
which the pythonfmu FMUs import inside the worker's own interpreter), the same Dask and
distributed versions as the driver, and the same Python minor version, on a platform the FMU
binaries support (pythonfmu ships linux64 and win64). Start them with one thread each and one
process per core (``dask worker ADDRESS --nworkers N --nthreads 1``): pythonfmu FMUs share one
interpreter per process, so runs in one worker process are serialized anyway. The local cluster
also turns off the workers' statistical profiler (a few per cent per run); on a cluster of your
own, ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False`` does the same.

Worker processes that loaded pythonfmu's own binary (FMUs built without the project's FMI
library) can abort at interpreter exit ("corrupted double-linked list", docs/pitfalls.md, pythonfmu 9); a
worker that ran such FMUs therefore leaves with ``os._exit`` once its interpreter starts to shut
down (an ``atexit`` hook), so the shutdown of a cluster prints nothing and never changes the
driver's exit code. With the project's library the workers exit normally.

Modules: :mod:`~cosim.sweep.spec` (the TOML specification), :mod:`~cosim.sweep.plan` (the runs
and the FMU bundle), :mod:`~cosim.sweep.worker` (what a worker runs), :mod:`~cosim.sweep.cluster`
(Dask), :mod:`~cosim.sweep.results` (the table), :mod:`~cosim.sweep.driver` (:func:`run_sweep`),
:mod:`~cosim.sweep.plot` (the trade-off figure), :mod:`~cosim.bench.sweep` (``python -m
cosim.sweep``); the command line is :mod:`cosim.commands.sweep`. Dask tasks refer to the
functions of :mod:`~cosim.sweep.worker` by name: workers need this project installed.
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
