"""The FMU adapter alone (cosim/core/fmi.py), on tiny FMUs built by pythonfmu: loading, the life
cycle, batches of values, and the one place where FMI statuses become exceptions.

The master's tests run the adapter inside an execution; these call it directly, as a script
that drives one FMU would, so that a failure points at the adapter and not at the master.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from cosim.core.fmi import FmuError, FmuInstance, FmuLibrary, StepDiscarded

from .tiny import QUADFMU, TINY, build_models, build_tiny


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    dest = tmp_path_factory.mktemp("fmi_fmus")
    out = build_models(dest, ["Gain", "TypesSource"])
    out["Faulty"] = build_tiny(TINY / "trel_faulty.py", dest, [QUADFMU])
    return out


def _started(fmus, model: str, name: str, values: dict | None = None) -> FmuInstance:
    inst = FmuInstance(FmuLibrary.load(fmus[model]), name)
    inst.setup_experiment(0.0, 1.0)
    inst.enter_initialization_mode()
    if values:
        inst.set_values(values)
    inst.exit_initialization_mode()
    return inst


def test_a_file_that_is_not_an_fmu_is_an_error_of_the_load(tmp_path):
    bogus = tmp_path / "Bogus.fmu"
    bogus.write_bytes(b"not a zip archive")
    with pytest.raises(FmuError) as e:
        FmuLibrary.load(bogus)
    assert e.value.call == "load" and e.value.time is None
    assert "Bogus.fmu" in str(e.value)


def test_the_library_describes_its_variables_and_is_loaded_once(fmus, tmp_path):
    copy = Path(shutil.copy2(fmus["Gain"], tmp_path / "Gain.fmu"))  # a file no other test loaded
    lib = FmuLibrary.load(copy)
    assert FmuLibrary.load(copy) is lib  # one loaded library per FMU file and process
    assert [v.name for v in lib.inputs()] == ["u"] and [v.name for v in lib.outputs()] == ["y"]
    k = lib.variables["k"]
    assert (k.causality, k.type, k.transfer_type) == ("parameter", "Real", "Real")
    assert lib.native is None  # which FMI library the FMU carries is known once its binary is loaded
    inst = FmuInstance(lib, "g")
    inst.free()
    assert lib.native is True  # the project's FMI library, not pythonfmu's binary


def test_a_batch_moves_values_in_one_call_each_way(fmus):
    inst = _started(fmus, "Gain", "g", {"k": 2.5})
    try:
        u, y = inst.batch(["u"]), inst.batch(["y"])
        assert (u.type, u.n, y.n) == ("Real", 1, 1)
        u.values[0] = 4.0
        inst.set_batch(u)
        inst.do_step(0.0, 0.01)
        inst.get_batch(y)
        assert y.values[0] == 10.0 and inst.time == pytest.approx(0.01)
        assert inst.get_values(["k", "u", "y"]) == {"k": 2.5, "u": 4.0, "y": 10.0}
    finally:
        inst.terminate()
        inst.free()


def test_values_of_every_type_by_name(fmus):
    inst = _started(fmus, "TypesSource", "src", {"i0": 3, "flag": True, "label": "tick"})
    try:
        got = inst.get_values(["i0", "flag", "label"])
        assert got == {"i0": 3, "flag": True, "label": "tick"}
        assert type(got["i0"]) is int and type(got["flag"]) is bool and type(got["label"]) is str
        with pytest.raises(ValueError, match=r"src\.i0 = 4294967297: outside the fmi2Integer range"):
            inst.set_values({"i0": 2**32 + 1})  # ctypes alone would keep the low 32 bits: 1
        with pytest.raises(KeyError, match=r"has no variable 'nope'"):
            inst.get_values(["nope"])
    finally:
        inst.terminate()
        inst.free()


def test_an_exception_in_the_slave_is_an_error_naming_instance_call_time_and_log(fmus):
    inst = _started(fmus, "Faulty", "f", {"mode": "raise", "fault_time": 0.02})
    try:
        inst.do_step(0.0, 0.01)
        with pytest.raises(FmuError) as e:
            inst.do_step(0.01, 0.01)
            inst.do_step(0.02, 0.01)
        err = e.value
        assert not isinstance(err, StepDiscarded)
        assert (err.instance, err.call, err.status) == ("f", "fmi2DoStep", "Error")
        assert err.time == pytest.approx(0.02)
        assert any("deliberate fault at t = 0.0200 s" in line for line in err.log)
        assert str(err).startswith("FMU instance 'f': fmi2DoStep returned Error at t = 0.02 s")
        assert not inst.fatal  # Error, not Fatal: terminate and free are still allowed
    finally:
        inst.terminate()
        inst.free()


def test_a_discard_says_whether_the_fmu_asks_to_terminate(fmus):
    inst = _started(fmus, "Faulty", "d", {"mode": "discard", "fault_time": 0.0})
    try:
        with pytest.raises(StepDiscarded) as e:
            inst.do_step(0.0, 0.01)
        assert e.value.status == "Discard" and e.value.call == "fmi2DoStep" and e.value.time == 0.0
        # the slave's do_step returned False without asking to end the run
        assert (e.value.terminated, e.value.last_successful_time) == (False, 0.0)
        assert "did not ask to terminate; its last successful time is 0 s; the master cannot repeat" in str(e.value)
    finally:
        inst.terminate()
        inst.free()


def test_free_is_idempotent_and_the_log_routes_to_its_instance(fmus):
    lib = FmuLibrary.load(fmus["Faulty"])
    a, b = FmuInstance(lib, "a"), FmuInstance(lib, "b")
    for inst in (a, b):
        inst.setup_experiment(0.0, 1.0)
        inst.enter_initialization_mode()
    a.set_values({"mode": "raise", "fault_time": 0.0})
    for inst in (a, b):
        inst.exit_initialization_mode()
    with pytest.raises(FmuError):
        a.do_step(0.0, 0.01)
    b.do_step(0.0, 0.01)
    assert any("deliberate fault" in line for line in a.log)
    assert not any("deliberate fault" in line for line in b.log)  # one logger, messages by instance
    for inst in (a, b):
        inst.terminate()
        inst.free()
        inst.free()  # a second free is no FMI call (it would be a use after free)
