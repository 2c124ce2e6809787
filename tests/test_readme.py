"""The README's own examples, run as a new user would copy them.

Every ``cosim ...`` command written in the README runs here: with a short stop time, the sweep
commands and the README's sweep spec with ``--dry-run``, the live view on a free port without
waiting. A command the README says fails must fail with the exit code it says. The tables'
reproduction commands are checked to be valid, and the rows that take less than a minute are
rerun and compared with the table.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from cosim.cli import run_cli

README = Path(__file__).resolve().parent.parent / "README.md"
TEXT = README.read_text()
SHORT = "0.3"


def inline_commands() -> list[str]:
    """Every inline `cosim ...` span of the README, with line breaks joined (placeholders left out)."""
    spans = {" ".join(m.split()) for m in re.findall(r"`(cosim [^`]+)`", TEXT)}
    concrete = [s for s in spans if not re.search(r"[\[\]<>]|\.\.\.|SCENARIO|FILE|SPEC|DIR\b|=M\b|ADDR", s)]
    # "cosim run" or "cosim run --live" in a sentence names a command; an example names a scenario
    return sorted(
        s for s in concrete if s.split()[1] not in ("run", "sweep") or (len(s.split()) > 2 and s.split()[2][0] != "-")
    )


def expected_exit(command: str) -> int:
    """0, unless the README says the command exits otherwise (its bad-input example exits 2, the
    check of an unstable design 4)."""
    if command.startswith("cosim check") and "feedforward=reduced" in command and "gain_rule=zeta" not in command:
        return 4
    return 2 if "attitude.rho=2 " in command + " " else 0


def adapt(command: str, fmu_dir: Path) -> list[str]:
    """The command as a test runs it: short, no figures, the session's FMUs, nothing waited for."""
    argv = shlex.split(command)[1:]
    argv = [str(fmu_dir / "quadcopter.ssd") if a == "build/fmus/quadcopter.ssd" else a for a in argv]
    if argv[0] == "run":
        if "--stop-time" in argv:
            argv[argv.index("--stop-time") + 1] = SHORT
        else:
            argv += ["--stop-time", SHORT]
        argv += ["--no-plot"]
        if "--live" in argv:
            argv = [a for a in argv if a != "--realtime"]
            if "--live-wait" in argv:
                argv[argv.index("--live-wait") + 1] = "0"
            argv += ["--port", "0"]
    elif argv[0] == "sweep":
        argv += ["--dry-run"]
    return argv


COMMANDS = inline_commands()


def test_the_readme_has_the_examples_this_file_runs():
    assert "cosim run paper --set posture.mu_x=5 --set attitude.rho=0.1 --stop-time 20 --json" in COMMANDS
    assert "cosim check --set posture.feedforward=reduced" in COMMANDS
    assert "cosim sweep mu_rho" in COMMANDS
    assert any("--live" in c for c in COMMANDS)
    assert any("attitude.rho=2" in c for c in COMMANDS)


@pytest.mark.parametrize("command", [c for c in COMMANDS if c.split()[1] in ("run", "check", "sweep")])
def test_every_readme_command_runs_as_written(command, fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    code = run_cli(adapt(command, fmu_dir))
    captured = capsys.readouterr()
    assert code == expected_exit(command), (command, captured.err[-2000:])
    assert "Traceback" not in captured.err


def readme_sweep_spec() -> str:
    (block,) = [b for b in re.findall(r"```toml\n(.*?)```", TEXT, re.S) if "[grid" in b]  # not the events one
    return block


def test_the_readme_sweep_spec_is_valid(fmu_dir, tmp_path, monkeypatch, capsys):
    spec = tmp_path / "readme.toml"
    spec.write_text(readme_sweep_spec())
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    monkeypatch.chdir(tmp_path)
    code = run_cli(["sweep", str(spec), "--dry-run"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    # 3 mu_x x 2 tied values x 2 rho, each with the 10 random draws
    assert "120 runs of scenario 'paper', 20 s each" in captured.out


# -- the effects table and its reproduction commands ------------------------------------------


def effect_rows() -> list[tuple[list[str], list[str]]]:
    """(table cells, cosim argv) per row of the effects table, from its numbered command list."""
    start = TEXT.index("| plant | final error [m]")
    table = TEXT[start : TEXT.index("\n\n", start)].splitlines()[2:]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in table]
    steps = TEXT[TEXT.index("The commands, row by row") :]
    steps = steps[: steps.index("\n\n", steps.index("1. "))]
    items = re.split(r"\n\d\. ", "\n" + steps.split("\n", 1)[1])[1:]
    argvs = []
    for item in items:
        item = " ".join(item.split())
        sets = re.findall(r"--set (\S+?)(?=[`\s])", item)
        m = re.search(r"`cosim run (\S+)", item)
        scenario = m.group(1) if m else "paper"
        argvs.append([scenario] + [a for s in sets for a in ("--set", s)])
    assert len(argvs) == len(cells) == 7
    return list(zip(cells, argvs))


ROWS = effect_rows()


@pytest.mark.parametrize("cells, argv", ROWS, ids=[r[0][0][:24] for r in ROWS])
def test_every_table_command_is_valid(cells, argv, fmu_dir, monkeypatch, capsys):
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    assert run_cli(["check", *argv]) == 0, capsys.readouterr().err


def _close(cell: str, value: float) -> bool:
    """``value`` rounds to the table's cell (as many significant digits as printed)."""
    text = cell.replace("**", "")
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(value - float(text)) <= 0.5 * 10**-decimals + 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("row", range(len(ROWS)), ids=[r[0][0][:24] for r in ROWS])
def test_table_rows_reproduce_from_their_commands(row, paper_run, fmu_dir, tmp_path, monkeypatch, capsys):
    """Every row of the effects table, run from its command as the README writes it (tests/test_claims.py
    has the other measured sentences of that section)."""
    cells, argv = ROWS[row]
    if argv == ["paper"]:  # the paper's own run: the session's
        m = paper_run[0]["metrics"]
    else:
        monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
        monkeypatch.chdir(tmp_path)
        assert run_cli(["run", *argv, "--json", "--no-log"]) == 0
        m = json.loads(capsys.readouterr().out)["metrics"]
    keys = ["final_position_error_m", "rms_position_error_m", "max_tilt_rad", "energy_J", "flight_time_min"]
    for cell, key in zip(cells[1:], keys, strict=True):
        assert _close(cell, m[key]), (cells[0], key, cell, m[key])
    if row == 0:  # "of the paper run's mean shaft power of 109.03 W, 109.00 W is what hovering costs"
        from quadmodel.params import PRESETS

        p = PRESETS["f450"]
        assert round(m["mean_power_W"], 2) == 109.03 and "109.03 W" in " ".join(TEXT.split())
        assert round(4 * p.b * p.hover_speed**3, 2) == 109.00
