"""The master's semantics alone (cosim/core/master.py), with tiny FMUs built by pythonfmu for this session.

The FMUs (scripts in ``tests/tiny_fmus/``, each with a module name of its own, docs/pitfalls.md, pythonfmu 4):

- ``Counter``: no inputs; outputs ``n`` (steps taken so far) and ``t`` (internal time, the end
  of its last step); no feedthrough;
- ``Integrator``: input ``u``, output ``y``, parameter ``y0``; y(t + h) = y(t) + h u(t); no
  feedthrough;
- ``Gain``: input ``u``, parameter ``k``, output ``y = k u`` declared as depending on ``u``
  (direct feedthrough);
- ``PlainGain``: the same on plain pythonfmu with no declared dependencies (FMI default: depends
  on every input, so feedthrough too).

Every expected sequence is computed by hand from the rules of the module docstring of
cosim/core/master.py (and libcosim's fixed-step rule for Jacobi, docs/pitfalls.md, libcosim); sample times
are integers and compared exactly; floating values are compared exactly where the FMU's
arithmetic is replayed operation by operation.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.core.master import NS, ConfigurationError, Execution, Observer
from cosim.core.system import Component, Connection, System, read_ssd, write_ssd

HERE = Path(__file__).resolve().parent
TINY = HERE / "tiny_fmus"
QUADFMU = HERE.parent / "fmu_src" / "quadfmu"
MS = 1_000_000  # ns

#: model -> (slave script, bundle quadfmu?)
SCRIPTS = {
    "Counter": ("tmaster_counter.py", True),
    "Integrator": ("tmaster_integrator.py", True),
    "Gain": ("tmaster_gain.py", True),
    "PlainGain": ("tmaster_plaingain.py", False),
}

GS, JACOBI = "gauss-seidel", "jacobi"


# -- fixtures and helpers ---------------------------------------------------------------------


@pytest.fixture(scope="session")
def tiny_fmus(tmp_path_factory) -> dict[str, Path]:
    """The four tiny FMUs, built once per session: model name -> FMU path."""
    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("tiny_fmus")
    out = {}
    for model, (script, bundle) in SCRIPTS.items():
        project = [QUADFMU] if bundle else []
        path = build_tiny(TINY / script, dest, project)
        assert path.name == f"{model}.fmu"
        out[model] = path
    return out


@pytest.fixture
def make_system(tiny_fmus, tmp_path):
    """``make_system(components, connections, stop_time=..., ...)``: write an .ssd, read it back.

    ``components``: ``(instance, model, step [s], {parameter: value})``;
    ``connections``: ``"a.y -> b.u"``.
    """
    fmu_dir = next(iter(tiny_fmus.values())).parent
    count = [0]

    def make(components, connections=(), *, stop_time=None, start_time=0.0, base_step=None) -> System:
        comps = [
            Component(name=c[0], source=tiny_fmus[c[1]], step_size=c[2], parameters=dict(c[3] if len(c) > 3 else {}))
            for c in components
        ]
        conns = []
        for text in connections:
            a, b = (x.strip() for x in text.split("->"))
            conns.append(Connection(*a.split("."), *b.split(".")))
        system = System(
            name="t",
            components=comps,
            connections=conns,
            start_time=start_time,
            stop_time=stop_time,
            base_step=base_step,
        )
        count[0] += 1
        path = write_ssd(system, tmp_path / f"system{count[0]}.ssd", source_prefix=f"{fmu_dir}/")
        return read_ssd(path)

    return make


class Recorder(Observer):
    """Copies every sample: (instance, t_ns, inputs, outputs)."""

    def __init__(self):
        self.rows = []
        self.names = {}

    def sample(self, ex, slot, t_ns):
        self.names.setdefault(slot.name, (list(slot.input_names), list(slot.output_names)))
        self.rows.append((slot.name, t_ns, slot.inputs.copy(), slot.outputs.copy()))

    def times(self, instance) -> list[int]:
        return [t for name, t, _, _ in self.rows if name == instance]

    def input(self, instance, var) -> list[float]:
        j = self.names[instance][0].index(var)
        return [float(i[j]) for name, _, i, _ in self.rows if name == instance]

    def output(self, instance, var) -> list[float]:
        j = self.names[instance][1].index(var)
        return [float(o[j]) for name, _, _, o in self.rows if name == instance]


def run(system, coupling=GS, stop_time=None) -> Recorder:
    """Run ``system``; the recorder also keeps steps, feedthrough flags and the final time."""
    rec = Recorder()
    with Execution(system, stop_time=stop_time, coupling=coupling, observers=[rec]) as ex:
        ex.run()
        rec.steps = {s.name: s.steps for s in ex.slots}
        rec.decimation = {s.name: s.decimation for s in ex.slots}
        rec.feedthrough = {s.name: s.feedthrough for s in ex.slots}
        rec.base_ns = ex.base_ns
        rec.end_ns = ex.time_ns
    return rec


def euler(y0, h, rates):
    """The Integrator's own arithmetic, replayed: [y_0, y_1, ...] with y_{k+1} = y_k + h * rates[k]."""
    ys = [y0]
    for u in rates:
        ys.append(ys[-1] + h * u)
    return ys


# -- 1. decimation --------------------------------------------------------------------------------


@pytest.mark.parametrize("coupling", [GS, JACOBI])
def test_decimation_samples_and_steps(make_system, coupling):
    system = make_system([("c1", "Counter", 0.001), ("c2", "Counter", 0.002), ("c10", "Counter", 0.010)], stop_time=0.1)
    rec = run(system, coupling)
    assert rec.base_ns == 1 * MS
    assert rec.decimation == {"c1": 1, "c2": 2, "c10": 10}
    assert rec.steps == {"c1": 100, "c2": 50, "c10": 10}
    assert rec.end_ns == 100 * MS
    for name, step_ns, steps in (("c1", 1 * MS, 100), ("c2", 2 * MS, 50), ("c10", 10 * MS, 10)):
        times = rec.times(name)
        assert len(times) == steps + 1
        assert times == [k * step_ns for k in range(steps + 1)]
        assert all(type(t) is int for t in times)
        # the output at a communication point is the number of steps taken before it
        assert rec.output(name, "n") == [float(k) for k in range(steps + 1)]
        # ... and the internal time is the communication point (within rounding of t + h)
        for k, t in enumerate(rec.output(name, "t")):
            assert abs(t - k * step_ns / NS) <= 1e-15, (name, k, t)


# -- 2. Gauss-Seidel: feedthrough evaluated in dependency order, no delay -------------------------

CHAIN = ["counter.n -> gain.u", "gain.y -> integrator.u"]


def chain(make_system, gain_model="Gain", y0=0.25, stop_time=0.1):
    # file order deliberately not the dependency order: the integrator first, the gain last
    return make_system(
        [
            ("integrator", "Integrator", 0.001, {"y0": y0}),
            ("counter", "Counter", 0.001),
            ("gain", gain_model, 0.001, {"k": 2.0}),
        ],
        CHAIN,
        stop_time=stop_time,
    )


@pytest.mark.parametrize("gain_model", ["Gain", "PlainGain"])
def test_gauss_seidel_chain_has_no_delay(make_system, gain_model):
    """PlainGain declares no dependencies: the FMI default (every input) makes it feedthrough too."""
    rec = run(chain(make_system, gain_model), GS)
    assert rec.feedthrough == {"integrator": False, "counter": False, "gain": True}
    N, h = 100, 0.001
    for name in ("counter", "gain", "integrator"):
        assert rec.times(name) == [k * MS for k in range(N + 1)]
    n = rec.output("counter", "n")
    assert n == [float(k) for k in range(N + 1)]
    assert rec.input("gain", "u") == n  # the counter's value of the same instant
    assert rec.output("gain", "y") == [2.0 * k for k in range(N + 1)]  # 2 n, no delay
    assert rec.input("integrator", "u") == rec.output("gain", "y")
    y = rec.output("integrator", "y")
    assert y == euler(0.25, h, [2.0 * k for k in range(N)])  # exact replay of y += h u
    for k in range(N + 1):  # closed form: y_k = y0 + h * sum_{j<k} 2 j = y0 + h k (k - 1)
        assert y[k] == pytest.approx(0.25 + h * k * (k - 1), rel=1e-13, abs=1e-15)


# -- 3. Jacobi: libcosim's rule, one step per feedthrough stage -----------------------------------


def test_jacobi_chain_one_step_delay(make_system):
    """All step from the same time with the inputs they hold; outputs are read after the step and
    transferred at the next tick (lcm 1 here). The counter has no feedthrough, so its value for
    t_k (read after its step of tick k-1) reaches the gain at tick k; the gain's value computed
    from that input only reaches the integrator at tick k + 1."""
    rec = run(chain(make_system), JACOBI)
    N, h = 100, 0.001
    for name in ("counter", "gain", "integrator"):
        assert rec.times(name) == [k * MS for k in range(N + 1)]
    n = [float(k) for k in range(N + 1)]
    assert rec.output("counter", "n") == n
    # gain input at tick k: the counter's output read after its step of tick k-1, i.e. its value
    # for t_k (= k; 0 from initialization at k = 0): no delay behind a non-feedthrough source
    gain_u = [float(k) for k in range(N + 1)]
    assert rec.input("gain", "u") == gain_u
    # gain output at tick k: read after its step of tick k-1, i.e. 2 * (its input of tick k-1)
    gain_y = [0.0] + [2.0 * gain_u[k - 1] for k in range(1, N + 1)]
    assert rec.output("gain", "y") == gain_y
    assert gain_y[1:] == [2.0 * (k - 1) for k in range(1, N + 1)]
    # integrator input at tick k: the gain's output read after tick k-1: one step behind the gain
    integ_u = [0.0] + [2.0 * gain_u[k - 1] for k in range(1, N + 1)]
    assert rec.input("integrator", "u") == integ_u
    assert rec.output("integrator", "y") == euler(0.25, h, integ_u[:N])


def test_jacobi_delays_add_along_chain(make_system):
    """counter -> g1 (x2) -> g2 (x3) -> integrator: Gauss-Seidel has no delay anywhere; Jacobi
    delays by one step per feedthrough stage: g2 sees 2 n_{k-1}, the integrator 6 n_{k-2}."""
    components = [
        ("counter", "Counter", 0.001),
        ("g2", "Gain", 0.001, {"k": 3.0}),
        ("g1", "Gain", 0.001, {"k": 2.0}),
        ("integrator", "Integrator", 0.001),
    ]
    connections = ["counter.n -> g1.u", "g1.y -> g2.u", "g2.y -> integrator.u"]
    N, h = 50, 0.001
    gs = run(make_system(components, connections, stop_time=0.05), GS)
    assert gs.input("g1", "u") == [float(k) for k in range(N + 1)]
    assert gs.input("g2", "u") == [2.0 * k for k in range(N + 1)]
    assert gs.input("integrator", "u") == [6.0 * k for k in range(N + 1)]
    assert gs.output("integrator", "y") == euler(0.0, h, [6.0 * k for k in range(N)])

    jac = run(make_system(components, connections, stop_time=0.05), JACOBI)
    assert jac.input("g1", "u") == [float(k) for k in range(N + 1)]
    assert jac.input("g2", "u") == [0.0] + [2.0 * (k - 1) for k in range(1, N + 1)]
    integ_u = [0.0, 0.0] + [6.0 * (k - 2) for k in range(2, N + 1)]
    assert jac.input("integrator", "u") == integ_u
    assert jac.output("integrator", "y") == euler(0.0, h, integ_u[:N])


# -- 4. multi-rate: zero-order hold; Jacobi transfers at multiples of lcm(d1, d2) -----------------


def hold_system(make_system, stop_time=0.05):
    """A 10 ms counter feeding 1 ms gains (its n and its internal time t) and a 1 ms counter
    feeding a 10 ms gain."""
    return make_system(
        [
            ("slow", "Counter", 0.010),
            ("fast", "Counter", 0.001),
            ("gn", "Gain", 0.001, {"k": 1.0}),
            ("gt", "Gain", 0.001, {"k": 1.0}),
            ("g10", "Gain", 0.010, {"k": 1.0}),
        ],
        ["slow.n -> gn.u", "slow.t -> gt.u", "fast.n -> g10.u"],
        stop_time=stop_time,
    )


@pytest.mark.parametrize("coupling", [GS, JACOBI])
def test_multirate_zero_order_hold(make_system, coupling):
    """Between the 10 ms counter's communication points its output is held: at the gain's tick m
    (t_m = m ms) the gain sees the counter's value of its last communication point at or before
    t_m, i.e. n = floor(m / 10) and t = 10 ms * floor(m / 10) -- never a value of the future.
    (Jacobi: the same, as the connection transfers at multiples of lcm(10, 1) = 10.)"""
    rec = run(hold_system(make_system), coupling)
    M = 50
    assert rec.times("gn") == [m * MS for m in range(M + 1)]
    assert rec.times("slow") == [j * 10 * MS for j in range(M // 10 + 1)]
    assert rec.output("slow", "n") == [float(j) for j in range(M // 10 + 1)]
    # fast producer -> slow consumer: the consumer sees the value of its own instant
    assert rec.times("g10") == [j * 10 * MS for j in range(M // 10 + 1)]
    assert rec.input("g10", "u") == [10.0 * j for j in range(M // 10 + 1)]
    # slow producer -> fast consumer: held between the producer's communication points
    gt_u = rec.input("gt", "u")
    causal = [(m, u) for m, u in enumerate(gt_u) if u > m * MS / NS + 1e-15]
    assert not causal, f"gain at t = m ms sees the counter's time of the future (m, u): {causal[:5]}"
    assert rec.input("gn", "u") == [float(m // 10) for m in range(M + 1)]


def test_jacobi_transfers_at_lcm_of_decimations(make_system):
    """Counter at 2 ms (d = 2) -> gain at 3 ms (d = 3), base 1 ms: the connection transfers only at
    ticks that are multiples of lcm(2, 3) = 6, even though both have stepped in between. At the
    gain's tick m the input is the counter's output at tick 6 floor(m / 6), which is
    3 floor(m / 6) (the counter stepped at 0, 2, ..., before it); the gain's recorded output is
    the one read after its previous step."""
    system = make_system(
        [("counter", "Counter", 0.002), ("gain", "Gain", 0.003, {"k": 2.0})],
        ["counter.n -> gain.u"],
        stop_time=0.06,
    )
    rec = run(system, JACOBI)
    assert rec.base_ns == 1 * MS and rec.decimation == {"counter": 2, "gain": 3}
    ticks = list(range(0, 61, 3))
    assert rec.times("gain") == [m * MS for m in ticks]
    assert rec.times("counter") == [m * MS for m in range(0, 61, 2)]
    u = [3.0 * (m // 6) for m in ticks]
    assert rec.input("gain", "u") == u
    assert rec.input("gain", "u")[:4] == [0.0, 0.0, 3.0, 3.0]  # ticks 0, 3, 6, 9
    assert rec.output("gain", "y") == [0.0] + [2.0 * u[i - 1] for i in range(1, len(ticks))]


# -- 5. feedback loop Integrator <-> Gain(-1): y' = -y ---------------------------------------------


def loop(make_system, stop_time=0.1):
    return make_system(
        [("integrator", "Integrator", 0.001, {"y0": 1.0}), ("gain", "Gain", 0.001, {"k": -1.0})],
        ["integrator.y -> gain.u", "gain.y -> integrator.u"],
        stop_time=stop_time,
    )


def test_feedback_gauss_seidel(make_system):
    """y_{k+1} = y_k + h (-y_k) = y_k (1 - h): the integrator acts on -y of the same instant."""
    rec = run(loop(make_system), GS)
    N, h = 100, 0.001
    y = rec.output("integrator", "y")
    u = rec.input("integrator", "u")
    assert len(y) == N + 1
    assert y[0] == 1.0 and u[0] == -1.0  # initial value propagated through the gain
    assert u == [-v for v in y]
    assert rec.input("gain", "u") == y and rec.output("gain", "y") == u
    for k in range(N):
        assert y[k + 1] == y[k] + h * -y[k]  # the integrator's arithmetic, exactly
        assert y[k + 1] == pytest.approx(y[k] * (1 - h), rel=1e-15)
    assert y[1] == pytest.approx(0.999, abs=1e-15)
    assert y[2] == pytest.approx(0.998001, abs=1e-15)
    assert y[3] == pytest.approx(0.997002999, abs=1e-15)
    assert y[N] == pytest.approx((1 - h) ** N, rel=1e-13)


def test_feedback_jacobi(make_system):
    """Jacobi: the integrator sees -y one step late: y_{k+1} = y_k - h y_{k-1} (k >= 1),
    y_1 = y_0 - h y_0 (the initial value reaches the integrator during initialization)."""
    rec = run(loop(make_system), JACOBI)
    N, h = 100, 0.001
    y = rec.output("integrator", "y")
    u = rec.input("integrator", "u")
    assert len(y) == N + 1
    assert y[0] == 1.0 and u[0] == -1.0
    assert u[1:] == [-v for v in y[:-1]]  # u_k = -y_{k-1}
    assert y[1] == y[0] + h * -y[0]
    for k in range(1, N):
        assert y[k + 1] == y[k] + h * -y[k - 1]
    assert y[1] == pytest.approx(0.999, abs=1e-15)
    assert y[2] == pytest.approx(0.998, abs=1e-15)
    assert y[3] == pytest.approx(0.997001, abs=1e-15)
    assert y[4] == pytest.approx(0.996003, abs=1e-15)


# -- 6. configuration errors -----------------------------------------------------------------------


def problems_of(system, **kwargs) -> list[str]:
    with pytest.raises(ConfigurationError) as info:
        with Execution(system, **kwargs) as ex:
            ex.run()
    assert isinstance(info.value.problems, list)
    return info.value.problems


def test_error_unknown_variable(make_system):
    system = make_system(
        [("counter", "Counter", 0.001), ("gain", "Gain", 0.001)], ["counter.n -> gain.nope"], stop_time=0.01
    )
    (p,) = problems_of(system)
    assert "'gain'" in p and "'nope'" in p
    system = make_system(
        [("counter", "Counter", 0.001), ("gain", "Gain", 0.001)], ["counter.m -> gain.u"], stop_time=0.01
    )
    (p,) = problems_of(system)
    assert "'counter'" in p and "'m'" in p


def test_error_step_not_multiple_of_base_step(make_system):
    system = make_system([("counter", "Counter", 0.002), ("gain", "Gain", 0.003)], stop_time=0.006, base_step=0.002)
    (p,) = problems_of(system)
    assert "'gain'" in p and "base step" in p and "0.003" in p


def test_error_stop_not_multiple_of_step(make_system):
    system = make_system([("counter", "Counter", 0.01), ("gain", "Gain", 0.001)], stop_time=0.015)
    (p,) = problems_of(system)
    assert "stop time" in p and "'counter'" in p and "0.01" in p
    # the same through the stop_time argument
    system = make_system([("counter", "Counter", 0.01)])
    (p,) = problems_of(system, stop_time=0.025)
    assert "stop time" in p and "'counter'" in p


def test_errors_all_reported_together(make_system):
    system = make_system(
        [("counter", "Counter", 0.002), ("gain", "Gain", 0.003)],
        ["counter.n -> gain.nope"],
        stop_time=0.006,
        base_step=0.002,
    )
    problems = problems_of(system)
    assert len(problems) == 2, problems
    assert any("'gain'" in p and "base step" in p for p in problems)
    assert any("'nope'" in p for p in problems)
    # four at once: two step sizes that do not divide the stop time, one off the base step, one variable
    system = make_system(
        [("counter", "Counter", 0.004), ("gain", "Gain", 0.003)],
        ["counter.n -> gain.nope"],
        stop_time=0.010,
        base_step=0.002,
    )
    problems = problems_of(system)
    assert len(problems) == 4, problems
    assert sum("stop time" in p for p in problems) == 2
    assert any("stop time" in p and "'counter'" in p for p in problems)
    assert any("stop time" in p and "'gain'" in p for p in problems)
    assert any("base step" in p and "'gain'" in p for p in problems)
    assert any("'nope'" in p for p in problems)


# -- 7. integer time ------------------------------------------------------------------------------


@pytest.mark.parametrize("coupling", [GS, JACOBI])
def test_integer_time_does_not_drift(make_system, coupling):
    rec = run(make_system([("counter", "Counter", 0.001)], stop_time=1.0), coupling)
    times = rec.times("counter")
    assert len(times) == 1001
    assert all(type(t) is int for t in times)
    assert times == [k * 1_000_000 for k in range(1001)]
    assert rec.steps == {"counter": 1000} and rec.end_ns == 1_000_000_000
    # the time handed to the FMU is t_ns / 1e9 (not a float sum): its t + h is within an ulp of
    # k ms, where a running float sum of 0.001 is off by far more after 1000 steps
    ts = rec.output("counter", "t")
    for k, t in enumerate(ts):
        assert abs(t - k / 1000) <= math.ulp(k / 1000), (k, t)
    acc, drifted = 0.0, 0
    for k in range(1, 1001):  # what accumulating float time would give instead
        acc += 0.001
        drifted += abs(acc - k / 1000) > math.ulp(k / 1000)
    assert drifted > 900


def test_start_time_offset(make_system):
    """Ticks run from t0 = the DefaultExperiment's startTime to its stopTime (absolute times, as in
    SSP and FMI): t_ns = t0 + k * step, with N = (stop - start) / step steps."""
    system = make_system([("counter", "Counter", 0.001)], start_time=0.5, stop_time=0.6)
    rec = run(system, GS)
    assert rec.times("counter") == [500 * MS + k * MS for k in range(101)]
    assert rec.steps == {"counter": 100}
    assert rec.output("counter", "t")[1] == pytest.approx(0.501, abs=1e-15)
