"""The errors that carry a list of problems share one base class, and print one line per problem."""

from __future__ import annotations

import pytest

from build_fmu.container import ContainerError
from cosim.analysis.stability import InvalidDesign
from cosim.commands import common
from cosim.core.system import SystemFileError
from cosim.core.wiring import ConfigurationError
from cosim.scenario.load import ScenarioError
from cosim.scenario.validate import ValidationError
from cosim.sweep.spec import SweepError
from cosim.util.problems import ProblemsError

WITH_SOURCE = [ScenarioError, SystemFileError, SweepError]
WITHOUT_SOURCE = [ValidationError, ConfigurationError, InvalidDesign]


@pytest.mark.parametrize("cls", WITH_SOURCE)
def test_errors_with_a_source_name_it_first(cls):
    e = cls("a.toml", ["x = 1 must be > 2", "y is unknown"])
    assert isinstance(e, ProblemsError) and isinstance(e, ValueError)
    assert e.problems == ["x = 1 must be > 2", "y is unknown"] and e.source == "a.toml"
    assert str(e) == "a.toml: x = 1 must be > 2; y is unknown"


@pytest.mark.parametrize("cls", WITHOUT_SOURCE)
def test_errors_without_a_source(cls):
    e = cls(["x = 1 must be > 2", "y is unknown"])
    assert isinstance(e, ProblemsError) and e.source is None
    assert str(e) == "x = 1 must be > 2; y is unknown"


def test_the_container_error_is_a_build_error_with_problems():
    from build_fmu.validation import BuildError

    e = ContainerError(["no fmucontainer"])
    assert isinstance(e, BuildError) and isinstance(e, ProblemsError)
    assert str(e) == "container FMU: no fmucontainer" and e.problems == ["no fmucontainer"]


def test_the_command_line_prints_one_line_per_problem(capsys):
    common.problems(ConfigurationError(["first", "second"]))
    common.problems(RuntimeError("plain"))
    assert capsys.readouterr().err.splitlines() == ["cosim: first", "cosim: second", "cosim: plain"]


def test_messages_name_a_causality_with_its_article():
    from cosim.util.problems import with_article

    assert [with_article(w) for w in ("output", "input", "parameter", "local", "independent")] == [
        "an output",
        "an input",
        "a parameter",
        "a local",
        "an independent",
    ]


def test_a_scenario_files_problems_carry_their_line_not_a_sentence_to_parse(tmp_path, monkeypatch, capsys):
    """The located form is data (line, message): a planted change of its sentence keeps file:line."""
    from cosim.scenario.load import load_scenario
    from cosim.util import problems as mod

    path = tmp_path / "s.toml"
    path.write_text('name = "s"\ncolour = 1\n\n[[events]]\ntime = -1.0\nset = { "plant.payload_mass" = 0.1 }\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert [(p.line, p.message) for p in info.value.problems] == [
        (
            2,
            "unknown key 'colour'; allowed: coupling, description, events, name, parameters, step_sizes, stop_time, system",
        ),
        (4, "events[0]: time = -1.0 must be a number of seconds >= 0"),
    ]

    def reworded(cls, line, message):
        self = str.__new__(cls, f"{message} (see the file)")
        self.line, self.message = line, message
        return self

    monkeypatch.setattr(mod.AtLine, "__new__", reworded)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    common.print_problems(info.value)
    assert capsys.readouterr().err.splitlines() == [
        f"cosim: {path}:2: unknown key 'colour'; allowed: coupling, description, events, name, parameters, "
        "step_sizes, stop_time, system",
        f"cosim: {path}:4: events[0]: time = -1.0 must be a number of seconds >= 0",
    ]
