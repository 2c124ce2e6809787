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
