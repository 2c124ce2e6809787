"""The master's run around the data flow (cosim/core/master.py): observers, manipulators, stop requests,
the non-finite check, the experiment handed to the FMUs, the life cycle, and Jacobi's grouped
transfers with several inputs. Written against the mutants of ``Execution`` that the data-flow
tests (tests/test_master.py, tests/test_types.py) left alive (tests/MUTANTS.md).

Tiny FMUs (tests/tiny_fmus): ``Counter`` (n = steps taken), ``Gain`` (y = k u, feedthrough) and
``Mix`` (y = a + 10 b + 100 c, feedthrough; t_start and t_stop report fmi2SetupExperiment),
``TypesSource`` (asks to terminate after ``stop_after`` steps) and ``TypesRelay`` (every FMI type
through; both described in tests/test_types.py).
Expected values follow from the rules of the module docstring of cosim/core/master.py, by hand.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cosim.core import master
from cosim.core.master import (
    NS,
    ConfigurationError,
    Execution,
    Manipulator,
    NonFiniteError,
    Observer,
    Port,
    RunInterrupted,
)
from cosim.core.system import Transformation

from .test_master import Recorder
from .tiny import build_models
from .tiny import tiny_system as system

MS = 1_000_000
GS, JACOBI = "gauss-seidel", "jacobi"
BOTH = pytest.mark.parametrize("coupling", [GS, JACOBI])


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    return build_models(tmp_path_factory.mktemp("loop_fmus"), ["Counter", "Gain", "Mix", "TypesSource", "TypesRelay"])


@pytest.fixture(autouse=True)
def _no_stop_request():
    master.clear_stop_request()
    yield
    master.clear_stop_request()


# Bus layout, in file order: c.n, c.t, a.y, g.y. g.y = 1e308 n: finite at n = 1, infinite at n = 2.
OVERFLOW = [("c", "Counter", 0.001), ("a", "Gain", 0.001, {"k": 1.0}), ("g", "Gain", 0.001, {"k": 1e308})]
OVERFLOW_LINKS = ["c.n -> a.u", "c.n -> g.u"]


class Calls(Observer):
    """Every call the master makes to an observer, with the execution it passed and its time then."""

    def __init__(self):
        self.calls = []

    def start(self, ex):
        self.calls.append(("start", ex, ex.time_ns))

    def sample(self, ex, slot, t_ns):
        self.calls.append(("sample", ex, slot.name, t_ns))

    def advanced(self, ex, t_ns):
        self.calls.append(("advanced", ex, t_ns, ex.time_ns))

    def finish(self, ex, error):
        self.calls.append(("finish", ex, error))

    def of(self, kind):
        return [c[1:] for c in self.calls if c[0] == kind]


class Progress(Observer):
    """Overrides only ``advanced``: the master must still call it (and never ``sample``)."""

    def __init__(self):
        self.times = []

    def advanced(self, ex, t_ns):
        self.times.append(t_ns)


# -- observers: what they are handed, and when ------------------------------------------------------


@BOTH
def test_observers_get_this_execution_and_advanced_every_progress_interval(fmus, coupling):
    calls, progress = Calls(), Progress()
    sys_ = system(fmus, [("c", "Counter", 0.001)], stop=0.035, start=2.0)
    with Execution(sys_, coupling=coupling, observers=[calls, progress], progress_interval=0.01) as ex:
        ex.run()
    start = 2 * NS
    assert [c[0] for c in calls.calls[:2]] == ["start", "sample"] and calls.calls[-1][0] == "finish"
    assert calls.of("start") == [(ex, start)]  # before initialization the execution is at its start
    assert calls.of("finish") == [(ex, None)]  # None: the run succeeded
    assert calls.of("sample") == [(ex, "c", start + k * MS) for k in range(36)]
    # after the ticks n = 0, 10, 20, 30 (every 10 ms: the interval in base steps), then at the stop time
    expected = [start + k * MS for k in (0, 10, 20, 30, 35)]
    assert calls.of("advanced") == [(ex, t, t) for t in expected]
    assert progress.times == expected
    assert ex.time_ns == start + 35 * MS and ex.terminated is None and ex.error is None
    assert (ex.stop_time, ex.duration) == (2.035, 0.035)  # absolute, as the constructor's; and how long


def test_the_default_progress_interval_is_a_tenth_of_a_second(fmus):
    progress = Progress()
    with Execution(system(fmus, [("c", "Counter", 0.01)], stop=0.35), observers=[progress]) as ex:
        ex.run()
    assert progress.times == [k * 10 * MS for k in (0, 10, 20, 30, 35)]


def test_a_progress_interval_shorter_than_the_base_step_reports_every_tick(fmus):
    progress = Progress()
    with Execution(
        system(fmus, [("c", "Counter", 0.002)], stop=0.006), observers=[progress], progress_interval=1e-4
    ) as ex:
        ex.run()
    assert progress.times == [0, 2 * MS, 4 * MS, 6 * MS]


@pytest.mark.parametrize("interval", [0.0, -1.0, math.inf, math.nan, "fast"])
def test_a_progress_interval_must_be_a_positive_number(fmus, interval):
    with pytest.raises(ConfigurationError) as info:
        Execution(system(fmus, [("c", "Counter", 0.001)]), progress_interval=interval)
    assert info.value.problems == [f"progress interval = {interval!r} s must be a finite number > 0"]


@BOTH
def test_a_run_an_fmu_ends_reports_its_last_time_and_is_no_error(fmus, coupling):
    calls = Calls()
    sys_ = system(fmus, [("src", "TypesSource", 0.01, {"stop_after": 3})], stop=0.1, start=1.0)
    with Execution(sys_, coupling=coupling, observers=[calls], progress_interval=0.01) as ex:
        ex.run()  # the step at 1.03 s returns fmi2Discard with fmi2Terminated
    times = [1 * NS + k * 10 * MS for k in range(4)]
    assert ex.terminated is not None and ex.time_ns == times[-1]
    assert calls.of("sample") == [(ex, "src", t) for t in times]
    assert calls.of("advanced") == [(ex, t, t) for t in times]  # the last one at the end
    assert calls.of("finish") == [(ex, None)]


def test_every_observer_finishes_when_one_fails_to_and_its_error_is_raised(fmus):
    class Broken(Observer):
        def finish(self, ex, error):
            raise OSError("disk full")

    later = Calls()
    with Execution(system(fmus, [("c", "Counter", 0.001)]), observers=[Broken(), later]) as ex:
        with pytest.raises(OSError, match="disk full"):
            ex.run()
    assert later.of("finish") == [(ex, None)]


def test_a_failed_run_hands_its_error_to_every_observer_and_keeps_it_over_theirs(fmus):
    class Broken(Observer):
        def finish(self, ex, error):
            raise OSError("disk full")

    first, last = Calls(), Calls()
    with Execution(system(fmus, OVERFLOW, OVERFLOW_LINKS), observers=[first, Broken(), last]) as ex:
        with pytest.raises(NonFiniteError) as info:
            ex.run()
    assert first.of("finish") == [(ex, info.value)] and last.of("finish") == [(ex, info.value)]
    assert ex.error is info.value


# -- manipulators and stop requests -----------------------------------------------------------------


class Ticks(Manipulator):
    """Records (execution, n, t_ns, ex.time_ns) before every tick; sets ``g.u`` = n + 0.5."""

    def __init__(self, stop_at=None, reasons=()):
        self.seen = []
        self.stop_at, self.reasons = stop_at, reasons

    def before_tick(self, ex, n, t_ns):
        self.seen.append((ex, n, t_ns, ex.time_ns))
        ex.set_input("g", "u", n + 0.5)
        if n == self.stop_at:
            for r in self.reasons:
                master.request_stop(r)


@BOTH
def test_manipulators_act_before_every_tick_with_its_number_and_time(fmus, coupling):
    ticks, rec = Ticks(), Recorder()
    sys_ = system(fmus, [("g", "Gain", 0.001, {"k": 2.0})], stop=0.004, start=1.0)
    with Execution(sys_, coupling=coupling, manipulators=[ticks], observers=[rec]) as ex:
        ex.run()
    start = 1 * NS
    assert ticks.seen == [(ex, n, start + n * MS, start + n * MS) for n in range(4)]
    # y = 2 u with u = n + 0.5 set before tick n: Gauss-Seidel reads a feedthrough output after
    # the inputs of its tick; Jacobi publishes it after the step (the final point keeps the last)
    if coupling == GS:
        assert rec.output("g", "y") == [1.0, 3.0, 5.0, 7.0, 7.0]
    else:
        assert rec.output("g", "y") == [0.0, 1.0, 3.0, 5.0, 7.0]


@BOTH
def test_a_stop_request_ends_the_run_at_the_next_tick_with_the_last_reason(fmus, coupling):
    ticks = Ticks(stop_at=3, reasons=("SIGINT", "SIGTERM", "SIGHUP"))
    sys_ = system(fmus, [("g", "Gain", 0.001)], stop=0.01, start=5.0)
    calls = Calls()
    with Execution(sys_, coupling=coupling, manipulators=[ticks], observers=[calls]) as ex:
        with pytest.raises(RunInterrupted) as info:
            ex.run()
    assert info.value.reason == "SIGHUP"
    assert info.value.time == pytest.approx(0.004, abs=1e-12)  # simulated time since the start
    assert [n for _, n, _, _ in ticks.seen] == [0, 1, 2, 3]
    assert calls.of("finish") == [(ex, info.value)]
    assert ex.time_ns == 5 * NS + 4 * MS


# -- the non-finite check ---------------------------------------------------------------------------


@BOTH
def test_a_non_finite_output_is_named_with_its_value_and_time(fmus, coupling):
    sys_ = system(fmus, OVERFLOW, OVERFLOW_LINKS, stop=0.01, start=3.0)
    with Execution(sys_, coupling=coupling) as ex:  # check_finite is on by default
        with pytest.raises(NonFiniteError) as info:
            ex.run()
    e = info.value
    assert (e.instance, e.signal, e.value) == ("g", "y", math.inf)
    # Gauss-Seidel: g reads n = 2 at tick 2 (2 ms); Jacobi: at tick 2 it steps with n = 1 and
    # publishes 1e308 * 2 after it, so the check of tick 3 (3 ms) sees it
    assert e.time == pytest.approx(0.002 if coupling == GS else 0.003, abs=1e-12)


@BOTH
def test_a_non_finite_output_at_the_stop_time_is_found_too(fmus, coupling):
    # g.y becomes infinite at 2 ms (Gauss-Seidel), or is published so at 3 ms (Jacobi): the stop time
    stop = 0.002 if coupling == GS else 0.003
    with Execution(system(fmus, OVERFLOW, OVERFLOW_LINKS, stop=stop, start=3.0), coupling=coupling) as ex:
        with pytest.raises(NonFiniteError) as info:
            ex.run()
    assert (info.value.instance, info.value.signal) == ("g", "y")
    assert info.value.time == pytest.approx(stop, abs=1e-12)


@BOTH
@pytest.mark.filterwarnings("ignore:overflow encountered in reduce:RuntimeWarning")
def test_finite_outputs_whose_sum_overflows_are_no_error(fmus, coupling):
    # at the stop time a.y = g.y = 1e308 (n = 1): each finite, their sum is not; Jacobi publishes
    # the gains' outputs one tick later
    comps = [("c", "Counter", 0.001), ("a", "Gain", 0.001, {"k": 1e308}), ("g", "Gain", 0.001, {"k": 1e308})]
    stop = 0.001 if coupling == GS else 0.002
    rec = Recorder()
    with Execution(system(fmus, comps, OVERFLOW_LINKS, stop=stop), coupling=coupling, observers=[rec]) as ex:
        ex.run()
    assert rec.output("g", "y")[-1] == 1e308 and not math.isfinite(np.add.reduce(ex.bus))


def test_the_check_can_be_switched_off(fmus):
    rec = Recorder()
    sys_ = system(fmus, OVERFLOW, OVERFLOW_LINKS, stop=0.003)
    with Execution(sys_, check_finite=False, observers=[rec]) as ex:
        ex.run()
    assert rec.output("g", "y") == [0.0, 1e308, math.inf, math.inf]


# -- the experiment, initialization and the life cycle -----------------------------------------------


def test_each_instance_gets_the_experiments_start_and_stop_time(fmus):
    rec = Recorder()
    with Execution(system(fmus, [("m", "Mix", 0.001)], stop=0.004, start=2.0), observers=[rec]) as ex:
        ex.run()
    assert set(rec.output("m", "t_start")) == {2.0} and set(rec.output("m", "t_stop")) == {2.004}
    rec = Recorder()
    with Execution(system(fmus, [("m", "Mix", 0.001)], stop=0.5), stop_time=0.002, observers=[rec]) as ex:
        ex.run()
    assert rec.output("m", "t_stop") == [0.002] * 3  # the run's stop time overrides the system's


def test_initialize_then_run_initializes_once_and_starts_at_the_start_time(fmus):
    rec = Recorder()
    with Execution(system(fmus, [("c", "Counter", 0.001)], stop=0.003, start=4.0), observers=[rec]) as ex:
        assert ex.time_ns == 4 * NS
        ex.initialize()
        assert ex.time_ns == 4 * NS
        ex.run()
    assert rec.output("c", "n") == [0.0, 1.0, 2.0, 3.0]


def test_the_execution_exposes_its_system_slots_and_buses(fmus):
    sys_ = system(fmus, [("g", "Gain", 0.001), ("c", "Counter", 0.001), ("m", "Mix", 0.001)], ["c.n -> g.u"])
    with Execution(sys_, record_outputs={"m": ["y"], "g": [], "c": ["t"]}) as ex:
        assert ex.system is sys_
        assert [(s.index, s.name) for s in ex.slots] == [(0, "g"), (1, "c"), (2, "m")]
        assert ex.buses["Real"] is ex.bus
        # record_outputs chooses what the bus keeps beyond the connected outputs (c.n feeds g.u)
        assert {s.name: s.output_names for s in ex.slots} == {"g": [], "c": ["n", "t"], "m": ["y"]}
        assert ex.slot("c").inputs.size == 0 and ex.slot("g").input_names == ["u"]
        ex.run()
        assert ex.bus.size == 3
    with Execution(sys_, record_outputs={"m": ["y"]}) as ex:  # the others: only what they feed
        assert {s.name: s.output_names for s in ex.slots} == {"g": [], "c": ["n"], "m": ["y"]}


def test_fmu_logging_is_handed_to_every_instance(fmus):
    sys_ = system(fmus, [("g", "Gain", 0.001), ("c", "Counter", 0.001)])
    for on in (True, False):
        with Execution(sys_, fmu_logging=on) as ex:
            assert [s.instance.logging_on for s in ex.slots] == [on, on]


def test_close_terminates_and_frees_every_instance_once(fmus):
    sys_ = system(fmus, [("c", "Counter", 0.001), ("g", "Gain", 0.001)], ["c.n -> g.u"])
    with Execution(sys_) as ex:
        ex.run()
        instances = [s.instance for s in ex.slots]
    assert all(i._freed and i._terminated for i in instances)
    ex.close()  # again: nothing left to do, no error
    with Execution(sys_) as ex:  # never initialized: freed without terminate
        instances = [s.instance for s in ex.slots]
    assert all(i._freed and not i._terminated for i in instances)


# -- Jacobi: several inputs of one instance, some transformed, grouped by their transfer period -------


@BOTH
def test_several_inputs_of_one_instance_some_transformed(fmus, coupling):
    """m.a from a 1 ms counter, m.b (x 2 + 0.5) and m.c from a 2 ms counter; m steps every 1 ms.

    Jacobi transfers a at every tick and b, c every second tick (lcm of the decimations), from the
    outputs published after the sources' previous steps; Gauss-Seidel reads them at the same instant.
    """
    comps = [("fast", "Counter", 0.001), ("slow", "Counter", 0.002), ("m", "Mix", 0.001)]
    links = ["fast.n -> m.a", "slow.n -> m.b", "slow.n -> m.c"]
    tr = {"slow.n -> m.b": Transformation("Linear", factor=2.0, offset=0.5)}
    rec = Recorder()
    with Execution(
        system(fmus, comps, links, stop=0.006, transformations=tr), coupling=coupling, observers=[rec]
    ) as ex:
        ex.run()
    ticks = range(7)
    slow = [float(n // 2) for n in ticks]  # slow.n at tick n: its steps so far (held between them)
    assert rec.input("m", "a") == [float(n) for n in ticks]
    assert rec.input("m", "b") == [2.0 * v + 0.5 for v in slow]
    assert rec.input("m", "c") == slow
    mixed = [a + 10 * b + 100 * c for a, b, c in zip(*(rec.input("m", x) for x in "abc"))]
    if coupling == GS:  # m is evaluated with the inputs of the same instant
        assert rec.output("m", "y") == mixed
    else:  # m publishes after its step, from the inputs it stepped with (no step at the stop time)
        assert rec.output("m", "y") == [mixed[0], *mixed[:-1]]  # initialization: the inputs of tick 0


def test_jacobi_transfers_at_the_stop_time_count_ticks_from_the_start(fmus):
    """Start 3 ms, stop 23 ms: 20 ticks of 1 ms. The 4 ms gain's input is transferred every fourth
    tick, so also at the stop time (tick 20), from the counter's 20 steps."""
    comps = [("c", "Counter", 0.001), ("g", "Gain", 0.004)]
    rec = Recorder()
    with Execution(
        system(fmus, comps, ["c.n -> g.u"], start=0.003, stop=0.020), coupling=JACOBI, observers=[rec]
    ) as ex:
        ex.run()
    assert rec.input("g", "u") == [0.0, 4.0, 8.0, 12.0, 16.0, 20.0]


def test_jacobi_sets_an_instances_inputs_only_at_the_ticks_a_transfer_reaches_it(fmus):
    """The 4 ms instances' inputs come from 1 ms sources: one FMI set per type every fourth tick
    (ticks 4, 8, 12, 16 and the stop time, 20), none at the ticks between."""
    comps = [
        ("c", "Counter", 0.001),
        ("g", "Gain", 0.004),
        ("src", "TypesSource", 0.001),
        ("relay", "TypesRelay", 0.004),
    ]
    links = ["c.n -> g.u", "src.i -> relay.i_in"]
    sets = []
    with Execution(system(fmus, comps, links, stop=0.02), coupling=JACOBI) as ex:
        ex.initialize()
        for s in ex.slots:
            inst, set_batch = s.instance, s.instance.set_batch

            def counted(b, inst=inst, set_batch=set_batch):
                if b.n:  # an empty batch makes no FMI call
                    sets.append((inst.name, b.type, ex.time_ns // MS))
                set_batch(b)

            inst.set_batch = counted
        ex.run()
    assert sets == [(name, t, n) for n in (4, 8, 12, 16, 20) for name, t in (("g", "Real"), ("relay", "Integer"))]


# -- Strings across the FMI boundary (a stand-in instance: no pythonfmu slave returns these) --------


class _StringInstance:
    """Returns ``values`` from every get and keeps what every set was given."""

    def __init__(self, values):
        self.values, self.sets = values, []

    def get_batch(self, batch):
        batch.values = list(self.values)

    def set_batch(self, batch):
        self.sets.append(list(batch.values))


def test_string_outputs_are_decoded_replacing_bad_bytes_and_null_is_empty():
    """A foreign FMU may return bytes that are not UTF-8, or NULL: neither may stop the run."""
    inst = _StringInstance([b"caf\xc3\xa9", b"\xff!", None])
    port = Port("String", ["a", "b", "c"], np.full(3, "", dtype=object), SimpleNamespace(values=None))
    Execution._get_other(SimpleNamespace(instance=inst, other_outputs=[port]))
    assert port.values.tolist() == ["café", "\ufffd!", ""]


def test_string_inputs_are_encoded_as_utf8():
    inst = _StringInstance([])
    port = Port("String", ["s"], np.array(["café"], dtype=object), SimpleNamespace(values=[None]))
    Execution._set_port(SimpleNamespace(instance=inst), port)
    assert inst.sets == [[b"caf\xc3\xa9"]]


def test_a_stop_request_is_seen_by_the_modules_that_look_it_up_without_importing_the_master():
    """The log writer's stall handling and the live server look the pending request up in
    sys.modules (they must not import the master); the first and the last reason."""
    from cosim.live.server import stop_requested
    from cosim.log.ring import _stop_reason

    assert _stop_reason() is None and stop_requested() is None
    master.request_stop("SIGTERM")
    master.request_stop("SIGINT")
    assert _stop_reason() == "SIGTERM" and stop_requested() == "SIGINT"
