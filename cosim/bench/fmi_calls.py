"""What one FMI call costs the master, measured through the FMI functions (``cosim bench``).

Three figures, in microseconds per call, each the best of several rounds (the least disturbed
by other load on a shared machine), through the same ctypes functions the master calls:

- ``fmi_get_real_60_us``: fmi2GetReal of 60 plant outputs, less the same call with no value
  reference (the ctypes call and the state check): the cost of moving 60 values;
- ``fmi_set_real_4_us``: fmi2SetReal of the plant's four rotor speeds, less the same call with
  none;
- ``fmi_do_step_overhead_us``: fmi2DoStep of the attitude controller, less an fmi2GetRealStatus
  call (the ctypes call with as many arguments, and the state check), less the slave's own
  ``do_step`` called in Python on an instance of the same class in the same state: what the
  library adds around the model's own work.

``fmi_call_ctypes_us`` is the cost those subtractions take away, for reference: the price of
any FMI call from Python, whatever the library does. Getting the values right after a step
calls into the slave to publish its outputs; that cost is the slave's, and is part of the
``do_step`` figure of the run (bench runs 2 and 4), not of these.
"""

from __future__ import annotations

import ctypes
import sys
import time
from pathlib import Path

ROUNDS = 7
CALLS = 20_000


def _per_call(fn, calls: int = CALLS, rounds: int = ROUNDS) -> float:
    """Best time of one call of ``fn`` [us] (fn runs ``calls`` times per round)."""
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn(calls)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def _repeat(f, *args):
    """A loop that calls ``f(*args)`` n times (for :func:`_per_call`)."""

    def calls(n: int) -> None:
        for _ in range(n):
            f(*args)

    return calls


def _ready(lib, name: str):
    from cosim.core.fmi import FmuInstance

    inst = FmuInstance(lib, name)
    inst.setup_experiment(0.0)
    inst.enter_initialization_mode()
    inst.exit_initialization_mode()
    return inst


def fmi_call_costs(fmu_dir: str | Path) -> dict:
    """The module docstring's figures for the FMUs in ``fmu_dir`` (any FMI library in them)."""
    from cosim.core.fmi import FmuLibrary

    fmu_dir = Path(fmu_dir)
    plant_lib = FmuLibrary.load(fmu_dir / "QuadcopterPlant.fmu")
    plant = _ready(plant_lib, "bench_plant")
    att_lib = FmuLibrary.load(fmu_dir / "AttitudeController.fmu")
    att = _ready(att_lib, "bench_attitude")
    try:
        comp = plant._component
        get, set_ = plant._get["Real"], plant._set["Real"]
        outputs = [v.name for v in plant_lib.outputs() if v.type == "Real"][:60]
        out = plant.batch(outputs)
        rotors = plant.batch(["w1", "w2", "w3", "w4"])
        plant.get_batch(rotors)
        none = (ctypes.c_uint * 1)()
        sink = (ctypes.c_double * 1)()
        status = ctypes.c_double()

        get60 = _repeat(get, comp, out.vrs, 60, out.values)
        get0 = _repeat(get, comp, none, 0, sink)
        set4 = _repeat(set_, comp, rotors.vrs, 4, rotors.values)
        set0 = _repeat(set_, comp, none, 0, sink)
        get60(1)
        ctypes_us = _per_call(get0)
        get_us = _per_call(get60) - ctypes_us
        set_us = _per_call(set4) - _per_call(set0)

        a = att._component
        do_step = att._do_step
        real_status = att._slave._functions["fmi2GetRealStatus"]
        h = 0.002
        clock = [0.0]

        def steps(n, f=do_step, c=a, h=h):
            t = clock[0]
            for _ in range(n):
                f(c, t, h, 1)
                t += h
            clock[0] = t

        null3 = _repeat(real_status, a, 2, ctypes.byref(status))

        slave = _python_twin(att_lib, "AttitudeController")
        py_clock = [0.0]

        def py_steps(n, step=slave.do_step, h=h):
            t = py_clock[0]
            for _ in range(n):
                step(t, h)
                t += h
            py_clock[0] = t

        step_us = _per_call(steps) - _per_call(null3) - _per_call(py_steps)
    finally:
        for inst in (plant, att):
            inst.terminate()
            inst.free()
    return {
        "fmi_get_real_60_us": get_us,
        "fmi_set_real_4_us": set_us,
        "fmi_do_step_overhead_us": step_us,
        "fmi_call_ctypes_us": ctypes_us,
        "fmi_library": "native" if plant_lib.native else "pythonfmu",
    }


def _python_twin(lib, cls_name: str):
    """An instance of the FMU's slave class in this process, initialized as the FMU instance is."""
    module_name = (Path(lib.unzip_dir) / "resources" / "slavemodule.txt").read_text().strip()
    cls = getattr(sys.modules[module_name], cls_name)
    slave = cls(instance_name="bench_twin", resources=str(Path(lib.unzip_dir) / "resources"))
    if lib.native:
        slave.fmi2_buffers()  # the same mode as the instance the library runs
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    return slave
