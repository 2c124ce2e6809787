"""``cosim bench``: what a co-simulation costs, measured side by side in one process.

Four runs of the paper scenario at the default rates (plant 1 kHz, attitude 500 Hz, posture and
trajectory 100 Hz), in this order, each repeated ``repeat`` times (the best wall time counts,
which is the least disturbed by other load on a shared machine):

1. the co-simulation with full MCAP logging (every channel of ``cosim run``);
2. the same without logging;
3. the same model package stepped in this process at the same rates by direct calls (no FMI,
   no master): the cost of the model itself;
4. the floor: the same master and the same FMI call pattern with FMUs that have the same
   variables but whose steps and evaluations do nothing: the cost of the machinery alone.

Equal scopes: every run times the stepping loop only. Loading, instantiating and initializing
the FMUs (runs 1, 2, 4) and computing the gains (run 3) happen before the clock starts; no run
has an observer except run 1's MCAP recorder, which is what run 1 measures; the final error is
read after the clock stops. A first round of all four runs is discarded (imports, unpacking, the
first load of each binary), then ``repeat`` timed rounds follow. ``work`` reports, per run, how
many steps each instance made (the direct run counts its own law evaluations), so that equal
work is checked, not assumed.

Run 1b, after run 2 in every round, is run 1 with the log encoded and written in the
simulation's loop as before the writer process (``writer="inline"``, the same file):
``real_time_factor_inline_log`` and ``logging_overhead_ratio_inline`` (1b / 2) measure the old
path beside the new one under the same load.

When libcosimpy is installed, a fifth run follows run 1 in every round: libcosim (OSP) on the
same .ssd with the same FMUs over the same simulated time, in a fresh process (libcosim loads its
own copies of the FMUs), its fixed-step algorithm stepping each instance at its own rate and a
time-series observer recording every Real output of the plant at every step (what run 1's
recorder logs of the plant); only ``simulate_until`` is timed, after a first step that
initializes. ``libcosim_ratio`` is its wall time over run 1's (both observe every plant output
each step), ``libcosim_ratio_no_log`` over run 2's.

Run 1 writes its log through the writer process (:mod:`cosim.log.writer`): ``log_wait_s`` is the
time its simulation waited for the writer (the ring full), ``log_writer_cpu_s`` the writer
process's CPU time from its start-up (its imports are done before the clock starts, like the
loading of the FMUs) to the finished file, and ``cpu_s`` each run's own CPU time in this
process (less disturbed than wall time by other load on a shared machine; reported, never
asserted). Run 1's wall time ends when its log is finished: what the writer still had to do
when the simulation reached the stop time counts.

Runs 1, 1b, 2 and 4 use the master's tick loop ``tick_loop`` asks for (:mod:`cosim.core.cloop`;
default ``$COSIM_TICK_LOOP``, else ``auto``: the compiled loop); ``tick_loops`` says which one
each ran.

Ratios: FMI overhead 2 / 3, logging overhead 1 / 2, floor 2 / 4, pipeline 1 / 3
(``pipeline_ratio``: everything between the model's own Python and the logged run).

Beyond the loops, measured after the rounds, each ``repeat`` times (the best counts):
``startup_s``, the wall time of a whole ``cosim run paper --stop-time 0.01 --no-plot`` in a fresh
process (its log in a temporary folder): what a user waits for before anything is simulated;
``figures_s``, the time to draw the paper's four figures after a run of ``stop_time`` (the run
itself untimed, in a fresh process, as after ``cosim run``: by the drawing processes started
with the run, :mod:`cosim.analysis.drawer`); ``startup_cpu_s`` and ``figures_cpu_s`` are their
CPU times (the start-up's with its log writer process; the figures' with the drawing processes'
whole lives, their imports included), which a shared machine disturbs less than their wall
times. These children run with Python's bytecode cache on (``PYTHONDONTWRITEBYTECODE`` removed
from their environment), as a user's Python has it; the first of them writes the cache, the
best of ``repeat`` counts. The cost of single FMI calls
(``fmi_get_real_60_us``, ``fmi_set_real_4_us``, ``fmi_do_step_overhead_us``) comes from
:mod:`cosim.bench.fmi_calls`, measured after the runs in the same process. Peak memory is the process's
peak resident set size; MCAP bytes per simulated second come from run 1's file. Wall times are
reported, never asserted: these machines are shared.
"""

from __future__ import annotations

import math
import resource
import sys
import tempfile
import time
from pathlib import Path

from cosim.scenario.load import load_scenario, with_overrides

NULL_SUFFIX = "_null"


def direct_loop(stop_time: float) -> dict:
    """Run 3: the paper's closed loop from the model package, in process, at the default rates.

    Same laws, same rates, same hold and ordering as the Gauss-Seidel co-simulation, so the
    final position error matches the co-simulation's (checked by the tests). Only the loop is
    timed; it counts its own law evaluations and plant steps (``work``).
    """
    from quadmodel import attitude, dynamics, gains, posture, trajectory
    from quadmodel.params import get_preset

    af = get_preset("f450")
    pg = gains.posture_gains(2.0, 2.0, 2.0)
    gt = (pg.k1_x, pg.k2_x, pg.k1_y, pg.k2_y, pg.k1_z, pg.k2_z)
    ag = gains.attitude_gains(pg.t_ss_min, 0.2, "paper")
    tr = trajectory.PaperTrajectory()
    s = [0.0] * 12
    s[8] = math.pi / 4
    h = 0.001
    n_ticks = round(stop_time / h)
    out = w = None
    n_outer = n_inner = 0
    c0 = time.process_time()
    t0 = time.perf_counter()
    for n in range(n_ticks):
        if n % 10 == 0:
            out = posture.posture_law(*s[0:6], s[6], s[7], s[9], s[10], tr.evaluate(n * h), gt, af.m, af.g)
            n_outer += 1
        if n % 2 == 0:
            w = attitude.attitude_law(
                *s[6:12], *out[1:10], out[0], ag.k1, ag.k2, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b
            )
            n_inner += 1
        F, tp, tt, ty = dynamics.mix(w[0], w[1], w[2], w[3], af.l, af.k, af.b)
        s = dynamics.rk4_step(s, F, tp, tt, ty, af, h)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "final_position_error_m": _final_error(s[0], s[1], s[2], n_ticks * h),
        "work": {"trajectory": n_outer, "posture": n_outer, "attitude": n_inner, "plant": n_ticks},
    }


def _final_error(x: float, y: float, z: float, t: float) -> float:
    from quadmodel import trajectory

    ref = trajectory.PaperTrajectory().evaluate(t)
    return math.sqrt((x - ref[0]) ** 2 + (y - ref[5]) ** 2 + (z - ref[10]) ** 2)


_NULL_SCRIPT = '''"""Bench floor: {model} with the same variables, doing nothing in its steps (cosim bench)."""

from {module} import {model} as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class {model}(Fmi2Slave):
    def evaluate(self):
        pass

    def step(self, t, h):
        return True
'''


def build_null_fmus(out_dir: Path, fmu_dir: Path | None = None) -> Path:
    """The floor's FMUs (same model identifiers and variables, no work) and their system file."""
    from build_fmu import builder, quadcopter
    from cosim.core.system import write_ssd

    out_dir.mkdir(parents=True, exist_ok=True)
    src = out_dir / "src"
    src.mkdir(exist_ok=True)
    project = [builder.FMU_SRC / p for p in builder.BUNDLED_PACKAGES]
    project += [builder.FMU_SRC / script for script in builder.SLAVES.values()]
    added = str(src) not in sys.path
    for model, script in builder.SLAVES.items():
        module = Path(script).stem
        path = src / f"{module}{NULL_SUFFIX}.py"
        path.write_text(_NULL_SCRIPT.format(model=model, module=module))
        if added:
            sys.path.insert(0, str(builder.FMU_SRC))
        try:
            builder.build_slave(path, out_dir, project)
        finally:
            if added:
                sys.path.remove(str(builder.FMU_SRC))
    return write_ssd(quadcopter.system(out_dir), out_dir / "quadcopter_null.ssd")


def _cosim(
    stop_time: float, *, log: Path | None, fmu_dir, system: Path | None = None, writer=None, tick_loop=None
) -> dict:
    """Runs 1, 2 and 4: only :meth:`Execution.run` is timed (module docstring, equal scopes)."""
    from dataclasses import replace

    from cosim.core.master import Execution
    from cosim.scenario.resolve import resolve_system

    scenario = with_overrides(load_scenario("paper"), stop_time=stop_time)
    if system is not None:
        scenario = replace(scenario, system=system)
    observers = []
    recorder = None
    if log is not None:
        from cosim.log.recorder import McapRecorder

        recorder = McapRecorder(log, metadata={"scenario": scenario.name, "bench": "logged"}, writer=writer)
        observers.append(recorder)
    ex = Execution(
        resolve_system(scenario, fmu_dir),
        stop_time=scenario.stop_time,
        coupling=scenario.coupling,
        step_sizes=scenario.step_sizes,
        parameters=scenario.parameters,
        observers=observers,
        tick_loop=tick_loop,
    )
    try:
        ex.initialize()
        if recorder is not None:
            recorder.wait_ready()  # its process started with the recorder, like the FMUs' loading
        c0 = time.process_time()
        t0 = time.perf_counter()
        ex.run()  # the recorder's finish (the writer done and reaped) is part of the run
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        plant = ex.slot("plant")
        state = dict(zip(plant.output_names, plant.outputs.tolist()))
        steps = {s.name: (ex.time_ns - ex.start_ns) // s.step_ns for s in ex.slots}
    finally:
        ex.close()
    stats = recorder.writer_stats if recorder is not None else {}
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "final_position_error_m": _final_error(state["x"], state["y"], state["z"], ex.time_ns / 1e9),
        "log_messages": recorder.messages if recorder is not None else None,
        "log_writer": stats.get("mode"),
        "log_wait_s": stats.get("wait_s", 0.0),
        "log_waits": stats.get("waits", 0),
        "log_writer_cpu_s": stats.get("writer_cpu_s", 0.0),
        "work": steps,
        "tick_loop": ex.tick_loop_used,
    }


_LIBCOSIM = """
import json, sys, time
from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

ssd, stop, base = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
log_output_level(CosimLogLevel.WARNING)
ex = CosimExecution.from_ssp_file(ssd)  # base step and StepSizeHints from the file
plant = ex.slave_index_from_instance_name("plant")
real, output = CosimVariableType.REAL.value, CosimVariableCausality.OUTPUT.value
outputs = [v.reference for v in ex.slave_variables(plant) if v.type == real and v.causality == output]
n = round(stop / base)
observer = CosimObserver.create_time_series(buffer_size=n + 10)
ex.add_observer(observer)
for ref in outputs:
    observer.start_time_series(plant, ref, CosimVariableType.REAL)
ex.step(1)  # initializes (not timed: the co-simulation runs initialize before their clock)
t0 = time.perf_counter()
ok = ex.simulate_until(round(stop * 1e9))
wall = time.perf_counter() - t0
status = ex.status()
_, steps, _ = observer.time_series_real_samples(plant, outputs[0], 1, n + 5)
print(json.dumps({"ok": bool(ok), "wall_s": wall, "plant_outputs": len(outputs),
                  "plant_samples": len(steps), "time_ns": int(status.current_time)}))
"""


def libcosim_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("libcosimpy") is not None


def _libcosim(stop_time: float, *, fmu_dir: Path) -> dict:
    """Run 5: libcosim on the same .ssd in a fresh process (module docstring)."""
    import json
    import subprocess

    from build_fmu import quadcopter

    proc = subprocess.run(
        [sys.executable, "-c", _LIBCOSIM, str(fmu_dir / "quadcopter.ssd"), repr(stop_time), repr(quadcopter.BASE_STEP)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"libcosim run failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    r = json.loads(lines[-1])
    if not r["ok"] or r["time_ns"] != round(stop_time * 1e9):
        raise RuntimeError(f"libcosim did not reach the stop time: {r}")
    # the plant's samples after steps 1..n (the first, initializing step included)
    return {"wall_s": r["wall_s"], "plant_outputs": r["plant_outputs"], "work": {"plant": r["plant_samples"]}}


def _child(code_or_args: list[str], what: str) -> str:
    import subprocess

    from cosim.util.processes import child_env

    env = child_env()
    # a user's Python keeps the modules' bytecode (__pycache__); with PYTHONDONTWRITEBYTECODE set
    # (as on some CI machines) every start would compile the project's modules again, about 60
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    proc = subprocess.run([sys.executable, *code_or_args], capture_output=True, text=True, timeout=600, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return proc.stdout


def startup_run(fmu_dir, out: Path, args: tuple[str, ...] = ()) -> dict:
    """``cosim run paper --stop-time 0.01 --no-plot`` in a fresh process: its wall time (``startup_s``)."""
    log = Path(out) / "startup.mcap"
    argv = ["-m", "cosim.cli", "run", "paper", "--stop-time", "0.01", "--no-plot", "--json", "--force"]
    argv += ["--out", str(log), "--fmu-dir", str(fmu_dir), *args]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    _child(argv, "the start-up run (cosim run paper --stop-time 0.01)")
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the run and its log writer, both reaped
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu}


_FIGURES = """
import json, resource, sys, time
from cosim.analysis.drawer import FigureDrawers, draw_figures
from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

stop, fmu_dir, out = float(sys.argv[1]), sys.argv[2], sys.argv[3]
drawers = FigureDrawers()  # as cosim run: started with the run, drawing when it ends
result = run_scenario(with_overrides(load_scenario("paper"), stop_time=stop), record=False, figures=True, fmu_dir=fmu_dir)
t0, c0 = time.perf_counter(), time.process_time()
written = draw_figures(result.figures, out, drawers).written
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
children = resource.getrusage(resource.RUSAGE_CHILDREN)  # the drawing processes, reaped
cpu += children.ru_utime + children.ru_stime
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "figures": len(written)}))
"""


def figures_run(stop_time: float, fmu_dir, out: Path) -> dict:
    """The paper's figures after a run of ``stop_time``, in a fresh process: the drawing's wall time."""
    import json

    stdout = _child(["-c", _FIGURES, repr(stop_time), str(fmu_dir), str(Path(out) / "figures")], "the figures run")
    return json.loads(stdout.strip().splitlines()[-1])


def _round(
    stop_time: float, *, log: Path, fmu_dir, null_system: Path, libcosim: bool = False, tick_loop=None
) -> dict[str, dict]:
    loop = {"tick_loop": tick_loop}
    runs = {"logged": _cosim(stop_time, log=log, fmu_dir=fmu_dir, writer="process", **loop)}
    if libcosim:
        runs["libcosim"] = _libcosim(stop_time, fmu_dir=Path(fmu_dir))
    return {
        **runs,
        "logged_inline": _cosim(stop_time, log=log, fmu_dir=fmu_dir, writer="inline", **loop),
        "no_log": _cosim(stop_time, log=None, fmu_dir=fmu_dir, **loop),
        "direct": direct_loop(stop_time),
        "floor": _cosim(stop_time, log=None, fmu_dir=fmu_dir, system=null_system, **loop),
    }


def run_bench(
    stop_time: float = 10.0, *, repeat: int = 2, fmu_dir: str | Path | None = None, tick_loop: str | None = None
) -> dict:
    """The runs (module docstring) and their ratios, as a dict of the ``--json`` keys."""
    from build_fmu import build

    fmu_dir = build(fmu_dir).out_dir
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        tmp = Path(tmp)
        null_system = build_null_fmus(tmp / "null")
        log = tmp / "bench.mcap"
        best: dict[str, dict] = {}
        more = {"libcosim": True} if libcosim_available() else {}
        if tick_loop is not None:
            more["tick_loop"] = tick_loop
        _round(stop_time, log=log, fmu_dir=fmu_dir, null_system=null_system, **more)  # warm-up, discarded
        for _ in range(max(1, repeat)):  # interleaved, so that a burst of load hits all runs alike
            for name, result in _round(stop_time, log=log, fmu_dir=fmu_dir, null_system=null_system, **more).items():
                if name not in best or result["wall_s"] < best[name]["wall_s"]:
                    best[name] = result
        mcap_bytes = log.stat().st_size
        startup = min((startup_run(fmu_dir, tmp) for _ in range(max(1, repeat))), key=lambda d: d["wall_s"])
        drawn = [figures_run(stop_time, fmu_dir, tmp) for _ in range(max(1, repeat))]
        figures = min(drawn, key=lambda d: d["wall_s"])
    from cosim.bench.fmi_calls import fmi_call_costs

    calls = fmi_call_costs(fmu_dir)
    rtf = {k: stop_time / v["wall_s"] for k, v in best.items()}
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    lc = best.pop("libcosim", None)
    libcosim = {}
    if lc is not None:
        libcosim = {
            "libcosim_ratio": lc["wall_s"] / best["logged"]["wall_s"],
            "libcosim_ratio_no_log": lc["wall_s"] / best["no_log"]["wall_s"],
            "real_time_factor_libcosim": rtf["libcosim"],
            "libcosim_wall_s": lc["wall_s"],
            "libcosim_work": {"plant": lc["work"]["plant"], "plant_outputs_observed": lc["plant_outputs"]},
        }
    logged = best["logged"]
    return {
        "stop_time": stop_time,
        "repeat": repeat,
        "wall_s": {k: v["wall_s"] for k, v in best.items()},
        "real_time_factor": rtf["logged"],
        "real_time_factor_no_log": rtf["no_log"],
        "real_time_factor_direct": rtf["direct"],
        "real_time_factor_floor": rtf["floor"],
        "fmi_overhead_ratio": best["no_log"]["wall_s"] / best["direct"]["wall_s"],
        "logging_overhead_ratio": best["logged"]["wall_s"] / best["no_log"]["wall_s"],
        "real_time_factor_inline_log": rtf["logged_inline"],
        "logging_overhead_ratio_inline": best["logged_inline"]["wall_s"] / best["no_log"]["wall_s"],
        "floor_ratio": best["no_log"]["wall_s"] / best["floor"]["wall_s"],
        "pipeline_ratio": best["logged"]["wall_s"] / best["direct"]["wall_s"],
        "startup_s": startup["wall_s"],
        "startup_cpu_s": startup.get("cpu_s"),
        "figures_s": figures["wall_s"],
        "figures_cpu_s": figures.get("cpu_s"),
        "figures_drawn": figures["figures"],
        "peak_rss_mb": peak_kb / 1024.0,
        "mcap_bytes_per_sim_s": mcap_bytes / stop_time,
        "log_messages_per_sim_s": best["logged"]["log_messages"] / stop_time,
        "final_position_error_m": {
            k: v["final_position_error_m"] for k, v in best.items() if k not in ("floor", "logged_inline")
        },
        "work": {k: v["work"] for k, v in best.items()},
        "warm_up_rounds": 1,
        **calls,
        "cpu_s": {k: v["cpu_s"] for k, v in best.items()},
        "log_writer": logged["log_writer"],
        # the tick loop each co-simulation ran (cosim.core.cloop): "c" or "python"
        "tick_loops": {k: v["tick_loop"] for k, v in best.items() if "tick_loop" in v},
        "log_wait_s": logged["log_wait_s"],
        "log_waits": logged["log_waits"],
        "log_writer_cpu_s": logged["log_writer_cpu_s"],
        **libcosim,
    }


def format_bench(r: dict) -> str:
    w = r["wall_s"]
    lines = [
        f"paper scenario, {r['stop_time']:g} s simulated, best of {r['repeat']} after a discarded warm-up round"
        " (wall time of the stepping loop, real-time factor):",
        f"  1. co-simulation, full MCAP log   {w['logged']:8.3f} s   {r['real_time_factor']:7.1f} x",
        f"  1b. the same, log written inline  {w['logged_inline']:8.3f} s   {r['real_time_factor_inline_log']:7.1f} x",
        f"  2. co-simulation, no log          {w['no_log']:8.3f} s   {r['real_time_factor_no_log']:7.1f} x",
        f"  3. model package, direct calls    {w['direct']:8.3f} s   {r['real_time_factor_direct']:7.1f} x",
        f"  4. floor (FMUs that do nothing)   {w['floor']:8.3f} s   {r['real_time_factor_floor']:7.1f} x",
    ]
    if "libcosim_ratio" in r:
        lines.append(
            f"  5. libcosim, same .ssd and FMUs {r['libcosim_wall_s']:8.3f} s   {r['real_time_factor_libcosim']:7.1f} x"
            f"   (libcosim / run 1: {r['libcosim_ratio']:.2f}, / run 2: {r['libcosim_ratio_no_log']:.2f})"
        )
    lines += [
        f"FMI overhead ratio (2/3)      {r['fmi_overhead_ratio']:.2f}",
        f"logging overhead ratio (1/2)  {r['logging_overhead_ratio']:.2f} (inline, 1b/2: "
        f"{r['logging_overhead_ratio_inline']:.2f})",
        f"floor ratio (2/4)             {r['floor_ratio']:.2f}",
        f"pipeline ratio (1/3)          {r['pipeline_ratio']:.2f}",
        f"start-up                      {r['startup_s']:.2f} s, CPU {r['startup_cpu_s']:.2f} s "
        "(cosim run paper --stop-time 0.01 --no-plot, fresh process)",
        f"figures                       {r['figures_s']:.2f} s, CPU {r['figures_cpu_s']:.2f} s for the paper's "
        f"{r['figures_drawn']} after a {r['stop_time']:g} s run",
        f"log writer ({r['log_writer']})          run 1 waited {r['log_wait_s']:.3f} s for it ({r['log_waits']} times); "
        f"its CPU {r['log_writer_cpu_s']:.2f} s, run 1's own {r['cpu_s']['logged']:.2f} s, run 2's {r['cpu_s']['no_log']:.2f} s",
        f"peak memory                   {r['peak_rss_mb']:.0f} MB",
        f"MCAP                          {r['mcap_bytes_per_sim_s'] / 1e3:.0f} kB per simulated second, "
        f"{r['log_messages_per_sim_s']:.0f} messages per simulated second",
        f"FMI calls ({r['fmi_library']} library, beyond the {r['fmi_call_ctypes_us']:.2f} us of a ctypes call): "
        f"get 60 Reals {r['fmi_get_real_60_us']:.2f} us, set 4 Reals {r['fmi_set_real_4_us']:.2f} us, "
        f"do_step {r['fmi_do_step_overhead_us']:.2f} us beyond the slave's own",
    ]
    return "\n".join(lines)
