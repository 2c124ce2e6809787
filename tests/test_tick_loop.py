"""The compiled tick loop (cosim.core.cloop) against the Python one (cosim.core.loops), the reference.

Each run is made twice on the same FMUs, once per loop, with the MCAP recorder and its writer
process (the observer the compiled loop serves in C); the two logs must be the same, message for
message (topic, times, payload bytes) as mcap's reader gives them, and byte for byte as files.
Every comparison also checks that the compiled loop did run the ticks (``c_ticks``), so that a
fallback cannot pass for it.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cosim.core import cloop
from cosim.core.events import Event, EventManipulator
from cosim.core.fmi import FmuError, StepDiscarded
from cosim.core.hooks import clear_stop_request
from cosim.core.master import Execution, NonFiniteError, Observer, request_stop
from cosim.core.system import Component, Connection, System, Transformation, load_system
from cosim.log.recorder import McapRecorder

from .test_types import SOURCE, typed_fmus  # noqa: F401  (the session fixture)

GS, JACOBI = "gauss-seidel", "jacobi"


def _messages(path: Path) -> list[tuple]:
    with open(path, "rb") as f:
        return [
            (channel.topic, schema.name if schema else "", m.log_time, m.publish_time, bytes(m.data))
            for schema, channel, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def _run(system, loop, log, *, events=(), error=None, **kwargs):
    """One run with the recorder; returns the execution (its error, if expected, caught)."""
    rec = McapRecorder(log, metadata={"test": "tick loop"}, writer="process")
    manip = []
    if events:
        m = EventManipulator(list(events))
        m.listeners.append(rec.event)
        manip.append(m)
    ex = Execution(system, observers=[rec], manipulators=manip, tick_loop=loop, **kwargs)
    with ex:
        if error is None:
            ex.run()
        else:
            with pytest.raises(error):
                ex.run()
    assert rec.committed
    return ex


def _same_logs(tmp_path, system, **kwargs) -> tuple[Execution, Execution]:
    py = _run(system, "python", tmp_path / "python.mcap", **kwargs)
    c = _run(system, "c", tmp_path / "c.mcap", **kwargs)
    assert py.tick_loop_used == "python" and c.tick_loop_used == "c"
    assert c._compiled.c_ticks > 0
    a, b = _messages(tmp_path / "python.mcap"), _messages(tmp_path / "c.mcap")
    assert len(a) == len(b) and len(a) > 10
    for i, (x, y) in enumerate(zip(a, b)):
        assert x == y, f"message {i}: {x[:4]} != {y[:4]}"
    assert (tmp_path / "python.mcap").read_bytes() == (tmp_path / "c.mcap").read_bytes()
    assert {s.name: s.steps for s in py.slots} == {s.name: s.steps for s in c.slots}
    return py, c


@pytest.fixture(scope="module")
def paper(fmu_dir):
    return load_system(Path(fmu_dir) / "quadcopter.ssd")


def test_paper_logs_are_the_same_from_both_loops(tmp_path, paper):
    _, c = _same_logs(tmp_path, paper, stop_time=1.5)
    assert c._compiled.python_ticks == 0  # the ring never wrapped in 1.5 s: every tick ran in C


def test_a_small_ring_leaves_its_wrapping_ticks_to_python_and_the_log_is_the_same(tmp_path, paper):
    """A 64 KiB ring wraps every few dozen ticks: those ticks run in Python, the others in C."""
    py = _run(paper, "python", tmp_path / "python.mcap", stop_time=0.5)
    rec = McapRecorder(tmp_path / "c.mcap", metadata={"test": "tick loop"}, buffer_bytes=64 * 1024)
    with Execution(paper, stop_time=0.5, observers=[rec], tick_loop="c") as c:
        c.run()
    assert c._compiled.python_ticks > 0 and c._compiled.c_ticks > 0
    assert py.tick_loop_used == "python"
    # the ring's size is not in the file: the two logs are the same
    assert _messages(tmp_path / "python.mcap") == _messages(tmp_path / "c.mcap")


def test_jacobi_logs_are_the_same_from_both_loops(tmp_path, paper):
    _same_logs(tmp_path, paper, stop_time=1.0, coupling=JACOBI)


def test_events_and_ramps_act_at_the_same_ticks_in_both_loops(tmp_path, paper):
    events = [
        Event(0.2505, {"plant.payload_mass": 0.05}),  # between two ticks: acts at the next one
        Event(0.4, {"plant.wind_speed": 2.0}, ramp=0.1),
        Event(0.45, {"plant.drag": 0.25, "plant.rotor_health_1": 0.9}),
    ]
    _, c = _same_logs(tmp_path, paper, stop_time=0.8, events=events)
    topics = [m[0] for m in _messages(tmp_path / "c.mcap")]
    assert topics.count("/events") == 5  # the drop, the ramp's start and end, and two variables at 0.45 s


def _typed_system(fmus, coupling_tr=True, stop=0.21) -> System:
    """TypesSource -> TypesRelay (tests/tiny_fmus): Real through a linear transformation,
    Integer, Boolean and an Enumeration; their String variables neither connected nor recorded."""
    comps = [
        Component("src", fmus["TypesSource"], step_size=0.01, parameters=dict(SOURCE)),
        Component("relay", fmus["TypesRelay"], step_size=0.03),
    ]
    tr = Transformation("Linear", factor=2.0, offset=-1.0) if coupling_tr else None
    conns = [
        Connection("src", "r", "relay", "r_in", tr),
        Connection("src", "i", "relay", "i_in"),
        Connection("src", "b", "relay", "b_in"),
        Connection("src", "mode", "relay", "mode_in"),
    ]
    return System(name="typed", components=comps, connections=conns, stop_time=stop)


TYPED_OUTPUTS = {"src": ["r", "i", "b", "mode"], "relay": ["r_out", "i_out", "b_out", "mode_out"]}


@pytest.mark.parametrize("coupling", [GS, JACOBI])
def test_a_system_of_other_fmus_and_types_gives_the_same_log(tmp_path, typed_fmus, coupling):  # noqa: F811
    _same_logs(tmp_path, _typed_system(typed_fmus), coupling=coupling, record_outputs=TYPED_OUTPUTS)


def test_an_fmu_that_asks_to_terminate_ends_both_loops_at_the_same_tick(tmp_path, typed_fmus):  # noqa: F811
    sys_ = _typed_system(typed_fmus)
    sys_.components[0].parameters["stop_after"] = 7
    py, c = _same_logs(tmp_path, sys_, record_outputs=TYPED_OUTPUTS)
    assert isinstance(c.terminated, StepDiscarded) and c.terminated.terminated
    assert c.time_ns == py.time_ns == 70_000_000 and str(c.terminated) == str(py.terminated)


def test_a_string_system_runs_the_python_loop_and_c_says_why(typed_fmus):  # noqa: F811
    sys_ = _typed_system(typed_fmus)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with Execution(sys_, tick_loop="c") as ex:
            ex.run()
    assert ex.tick_loop_used == "python"
    assert [str(w.message) for w in seen if issubclass(w.category, cloop.TickLoopWarning)] == [
        "the compiled tick loop cannot run this: instance 'src' has String variables (Python objects); "
        "the Python loop runs"
    ]


def test_an_observer_that_samples_in_python_sees_every_sample_of_the_python_loop(paper):
    """The compiled loop stops before the steps of a tick with samples: the observer sees the same
    values at the same points (here: every sample's values and the bus, copied)."""
    seen = {}

    class Copy(Observer):
        def sample(self, ex, slot, t_ns):
            seen[loop].append((slot.name, t_ns, ex.time_ns, slot.outputs.tolist(), slot.inputs.tolist()))

    for loop in ("python", "c"):
        seen[loop] = []
        with Execution(paper, stop_time=0.05, observers=[Copy()], tick_loop="auto" if loop == "c" else loop) as ex:
            ex.run()
        assert ex.tick_loop_used == loop
    assert len(seen["c"]) == 51 + 26 + 6 + 6  # 1 kHz, 500 Hz, 100 Hz x2, each with t = stop
    assert seen["c"] == seen["python"]


def test_beside_observers_that_only_read_the_recorder_samples_in_c_and_the_log_and_metrics_are_the_same(
    tmp_path, paper
):
    """cosim run's case: the metrics (reads_only) sample in Python while the recorder's samples
    are made in C; the log is the Python loop's byte for byte and so are the metrics. Beside an
    observer that does not say it only reads, the recorder samples in Python again."""
    from cosim.analysis.metrics import TrackingMetrics

    class Reader(Observer):
        def sample(self, ex, slot, t_ns):
            pass

    results = {}
    for loop in ("python", "c"):
        metrics = TrackingMetrics()
        rec = McapRecorder(tmp_path / f"{loop}.mcap", metadata={"test": "reads only"}, writer="process")
        with Execution(paper, stop_time=0.2, observers=[metrics, rec], tick_loop=loop) as ex:
            ex.run()
        results[loop] = metrics.result(0.2)
        if loop == "c":
            assert ex._compiled.ring is not None and ex._compiled.python_samplers == [metrics]
    assert results["c"] == results["python"] and results["c"]["max_position_error_m"] > 0
    assert (tmp_path / "python.mcap").read_bytes() == (tmp_path / "c.mcap").read_bytes()
    rec = McapRecorder(tmp_path / "other.mcap", metadata={"test": "reads only"}, writer="process")
    reader = Reader()
    with Execution(paper, stop_time=0.05, observers=[reader, rec], tick_loop="c") as ex:
        ex.run()
    assert ex._compiled.ring is None and ex._compiled.python_samplers == [reader, rec]


@pytest.mark.slow  # the paper, Jacobi and Python-sampler tests give the same logs in the quick set
def test_cosim_run_writes_the_same_log_summary_and_figures_with_both_loops(tmp_path, fmu_dir):
    """The main job: the metrics, the recorder and the figures sample in Python, in their order."""
    import json

    from .test_cli import cosim

    out = {}
    for loop in ("python", "c"):
        env_log = tmp_path / f"{loop}.mcap"
        import os

        os.environ[cloop.ENV] = loop
        try:
            r = cosim("run", "paper", "--stop-time", "1", "--json", "--out", env_log, fmu_dir=fmu_dir)
        finally:
            del os.environ[cloop.ENV]
        assert r.returncode == 0, r.stderr
        assert "tick loop" not in r.stderr  # with c, the Python loop would have said why
        summary = json.loads(r.stdout)
        figures = [Path(f).read_bytes() for f in summary.pop("figures")]
        for key in ("wall_s", "real_time_factor", "loop_s", "log_writer", "log"):
            summary.pop(key)
        out[loop] = (summary, figures, _messages(env_log))
    assert out["python"][0] == out["c"][0] and out["python"][0]["metrics"]
    assert out["python"][1] == out["c"][1] and len(out["c"][1]) == 4
    assert out["python"][2] == out["c"][2]


def test_without_a_compiler_the_python_loop_runs_after_one_warning(tmp_path, paper, monkeypatch):
    monkeypatch.setattr(cloop, "_library", [])  # as in a fresh process
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))  # nothing compiled earlier
    monkeypatch.delenv(cloop.ENV, raising=False)
    used = []
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        for loop in ("auto", "c", None):
            with Execution(paper, stop_time=0.05, tick_loop=loop) as ex:
                ex.run()
            used.append(ex.tick_loop_used)
            assert ex.slot("plant").steps == 50
    assert used == ["python", "python", "python"]
    messages = [str(w.message) for w in seen if issubclass(w.category, cloop.TickLoopWarning)]
    assert len(messages) == 1 and "no C compiler" in messages[0] and "no-such-cc" in messages[0]
    assert not (tmp_path / "cache").exists()


def test_the_loop_is_chosen_by_the_environment_and_a_wrong_name_is_refused(paper, monkeypatch):
    monkeypatch.setenv(cloop.ENV, "python")
    with Execution(paper, stop_time=0.01) as ex:
        ex.run()
    assert ex.tick_loop_used == "python"
    monkeypatch.setenv(cloop.ENV, "C")
    with pytest.raises(ValueError, match="tick loop 'C': expected one of auto, c, python"):
        Execution(paper, stop_time=0.01)


def test_a_non_finite_output_raises_the_same_error_in_both_loops(paper):
    errors = []
    for loop in ("python", "c"):
        with Execution(paper, stop_time=1.0, tick_loop=loop, parameters={"plant": {"x0": 1e308}}) as ex:
            with pytest.raises((NonFiniteError, FmuError)) as e:
                ex.run()
        errors.append((type(e.value), str(e.value), ex.time_ns, {s.name: s.steps for s in ex.slots}))
    assert errors[0] == errors[1]


def test_a_stop_request_stops_the_compiled_loop_at_the_next_tick(paper):
    class StopAt(Observer):
        def advanced(self, ex, t_ns):
            if t_ns - ex.start_ns >= 200_000_000:
                request_stop("SIGINT")

    from cosim.core.master import RunInterrupted

    try:
        with Execution(paper, stop_time=1.0, observers=[StopAt()], tick_loop="c") as ex:
            with pytest.raises(RunInterrupted) as e:
                ex.run()
    finally:
        clear_stop_request()
    assert ex.tick_loop_used == "c"
    assert e.value.time == pytest.approx(0.201) and ex.slot("plant").steps == 201


def test_a_signal_inside_a_tick_of_the_compiled_loop_stops_it_at_the_next_tick(paper):
    """No progress observer: the C loop runs up to a thousand ticks per call, so only its own
    reading of the stop flag ends the run at the next tick (the handler runs inside an FMU's step)."""
    import signal

    from cosim.core.master import RunInterrupted

    asked = []
    holder = {}

    def handler(signum, frame):
        asked.append(holder["ex"].time_ns)  # the tick the C loop is in
        request_stop("SIGALRM")

    old = signal.signal(signal.SIGALRM, handler)
    try:
        with Execution(paper, stop_time=30.0, tick_loop="c") as ex:
            holder["ex"] = ex
            ex.initialize()
            signal.setitimer(signal.ITIMER_REAL, 0.2)
            with pytest.raises(RunInterrupted) as e:
                ex.run()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        clear_stop_request()
    assert len(asked) == 1 and ex.tick_loop_used == "c"
    assert 0 < round(e.value.time * 1e9) - asked[0] <= 1_000_000  # the next tick, 1 ms later


def test_the_compiled_loop_hands_the_ring_to_the_writer_while_it_runs(tmp_path, paper):
    """A killed run's writer has all but the last moments: the ring is handed over during the run."""
    seen = []

    class Published(Observer):
        def advanced(self, ex, t_ns):
            seen.append(rec._rw.published)  # how far the writer was told the ring is filled

    rec = McapRecorder(tmp_path / "c.mcap", writer="process")
    with Execution(paper, stop_time=2.0, observers=[rec, Published()], tick_loop="c") as ex:
        ex.run()
    assert ex.tick_loop_used == "c" and ex._compiled.ring is not None and len(set(seen[:-1])) > 3


def test_a_wrong_tick_loop_in_the_environment_is_exit_2_with_a_message(tmp_path, monkeypatch):
    from .test_cli import cosim

    monkeypatch.setenv(cloop.ENV, "fast")
    runs = (("run", "paper", "--stop-time", "0.01", "--no-log"), ("bench", "--stop-time", "0.01"))
    for args in runs + (("sweep", "mu_rho", "--out", str(tmp_path / "sweep")),):  # a sweep: not a failure per run
        r = cosim(*args, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert r.stderr.strip() == "cosim: $COSIM_TICK_LOOP: tick loop 'fast': expected one of auto, c, python"


@pytest.fixture(scope="module")
def faulty_fmus(tmp_path_factory):
    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("tick_loop_faulty")
    quadfmu = Path(__file__).resolve().parent.parent / "fmu_src" / "quadfmu"
    tiny = Path(__file__).resolve().parent / "tiny_fmus"
    return {
        p.stem: p for p in (build_tiny(tiny / s, dest, [quadfmu]) for s in ("trel_faulty.py", "tmaster_counter.py"))
    }


@pytest.mark.parametrize("mode, error", [("raise", FmuError), ("discard", StepDiscarded), ("nan", NonFiniteError)])
def test_an_fmu_fault_is_the_same_exception_and_the_same_log_in_both_loops(tmp_path, faulty_fmus, mode, error):
    """An exception in a step (fmi2Error, with the FMU's own Error messages logged from inside the
    C loop's tick), a Discard, a NaN output: the same exception, text and log, message for message."""
    sys_ = System(
        name="faulty",
        components=[
            Component("counter", faulty_fmus["Counter"], step_size=0.001),
            Component("faulty", faulty_fmus["Faulty"], step_size=0.002, parameters={"mode": mode, "fault_time": 0.05}),
        ],
        connections=[Connection("counter", "n", "faulty", "u")],
        stop_time=0.2,
    )
    runs = []
    for loop in ("python", "c"):
        rec = McapRecorder(tmp_path / f"{loop}.mcap", writer="process")
        with Execution(sys_, observers=[rec], tick_loop=loop) as ex:
            with pytest.raises(error) as e:
                ex.run()
        assert ex.tick_loop_used == loop
        runs.append((type(e.value), str(e.value), ex.time_ns, {s.name: s.steps for s in ex.slots}))
    assert runs[0] == runs[1]
    logs = [_messages(tmp_path / f"{loop}.mcap") for loop in ("python", "c")]
    assert logs[0] == logs[1]
    texts = [m[4] for m in logs[1] if m[0] == "/log"]
    assert any(b"deliberate" in t for t in texts) == (mode != "nan")


_PYTHONFMU_RUN = """
import os, sys
from cosim.core.master import Execution
from cosim.core.system import load_system
from cosim.log.recorder import McapRecorder
ssd, out = sys.argv[1], sys.argv[2]
used = []
for loop in ("python", "c"):
    rec = McapRecorder(os.path.join(out, loop + ".mcap"), metadata={"test": "tick loop"})
    with Execution(load_system(ssd), stop_time=0.5, observers=[rec], tick_loop=loop) as ex:
        ex.run()
    used.append(ex.tick_loop_used + ":" + ",".join(str(s.instance.library.native) for s in ex.slots))
print(" ".join(used))
sys.stdout.flush()
os._exit(0)  # pythonfmu's binary may abort at interpreter exit (cosim.core.fmi, exit)
"""


@pytest.mark.slow
def test_fmus_with_pythonfmus_own_binary_give_the_same_log_in_the_compiled_loop(tmp_path):
    """pythonfmu's binary takes the GIL itself at each call, as the project's FMI library does: the
    compiled loop (which runs with the GIL released) drives it as fmpy does. In a child process,
    which may leave with os._exit (pythonfmu's binary at exit)."""
    import os
    import subprocess
    import sys

    from .test_cli import cosim

    r = cosim("build", "--out", tmp_path / "fmus", "--bridge", "pythonfmu")
    assert r.returncode == 0, r.stderr
    child = subprocess.run(
        [sys.executable, "-c", _PYTHONFMU_RUN, str(tmp_path / "fmus" / "quadcopter.ssd"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ),
    )
    assert child.returncode == 0, child.stderr
    assert child.stdout.split() == ["python:False,False,False,False", "c:False,False,False,False"]
    assert _messages(tmp_path / "python.mcap") == _messages(tmp_path / "c.mcap")
