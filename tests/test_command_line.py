"""The command line a script can use: exit codes that say the answer, a strict parser, --version."""

from __future__ import annotations

import json
import shutil

import pytest

from cosim.cli import build_parser, run_cli
from cosim.commands.common import EXIT_DAMAGED, EXIT_UNFINISHED, EXIT_UNSTABLE, EXIT_USAGE


def cli(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = run_cli([str(a) for a in args])
    except SystemExit as e:  # argparse: --version, --help and usage errors
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_check_exits_with_its_own_code_for_an_unstable_design(fmu_dir, capsys):
    code, out, _ = cli(capsys, "check", "--fmu-dir", fmu_dir)
    assert code == 0 and "stable" in out
    code, out, _ = cli(capsys, "check", "--set", "posture.feedforward=reduced", "--fmu-dir", fmu_dir, "--json")
    assert code == EXIT_UNSTABLE == 4 and json.loads(out)["stable"] is False


def test_check_exits_4_for_a_design_unstable_only_sampled(fmu_dir, capsys, tmp_path):
    from cosim.scenario.load import BUILTIN_DIR

    slow = tmp_path / "slow.toml"  # the inner loop at 10 ms, a fast inner design: stable continuous only
    slow.write_text((BUILTIN_DIR / "paper.toml").read_text().replace("attitude = 0.002", "attitude = 0.01"))
    sets = ["--set", "attitude.gain_rule=zeta", "--set", "attitude.zeta=1", "--set", "attitude.rho=0.005"]
    code, out, _ = cli(capsys, "check", slow, *sets, "--json", "--fmu-dir", fmu_dir)
    d = json.loads(out)
    assert d["stable"] is True and d["sampled_stable"] is False and code == EXIT_UNSTABLE


@pytest.fixture(scope="module")
def finished_log(tmp_path_factory, fmu_dir):
    log = tmp_path_factory.mktemp("info") / "p.mcap"
    assert (
        run_cli(["run", "paper", "--stop-time", "2.5", "--out", str(log), "--no-plot", "--fmu-dir", str(fmu_dir)]) == 0
    )
    return log


def test_info_exits_with_a_code_for_unfinished_and_for_damaged_logs(finished_log, tmp_path, capsys):
    assert cli(capsys, "info", finished_log)[0] == 0
    data = finished_log.read_bytes()
    unfinished = tmp_path / "unfinished.mcap"
    unfinished.write_bytes(data[: len(data) * 2 // 3])  # what a killed run leaves: no summary
    code, out, _ = cli(capsys, "info", unfinished)
    assert code == EXIT_UNFINISHED == 5 and "NOT finished" in out
    from mcap.reader import make_reader

    with open(finished_log, "rb") as f:
        chunk = next(iter(make_reader(f).get_summary().chunk_indexes))
    damaged = tmp_path / "damaged.mcap"
    shutil.copy(finished_log, damaged)
    with open(damaged, "r+b") as f:  # one byte of the first chunk's compressed records
        at = chunk.chunk_start_offset + chunk.chunk_length - 10
        f.seek(at)
        byte = f.read(1)
        f.seek(at)
        f.write(bytes([byte[0] ^ 0xFF]))
    code, out, _ = cli(capsys, "info", damaged, "--json")
    assert code == EXIT_DAMAGED == 6 and json.loads(out)["damaged"] >= 1
    both = tmp_path / "both.mcap"  # damaged and not finished: damaged is the worse news
    both.write_bytes(damaged.read_bytes()[: len(data) * 2 // 3])
    code, out, _ = cli(capsys, "info", both, "--json")
    assert not json.loads(out)["complete"] and code == EXIT_DAMAGED


@pytest.mark.parametrize("repeat", ["0", "-1", "two"])
def test_bench_refuses_a_repeat_below_one(capsys, repeat):
    code, _, err = cli(capsys, "bench", "--repeat", repeat)
    assert code == EXIT_USAGE and "--repeat" in err and "Traceback" not in err


def test_options_are_never_abbreviated(capsys):
    code, _, err = cli(capsys, "run", "paper", "--stop-tim", "5", "--no-log")
    assert code == EXIT_USAGE and "--stop-tim" in err


def test_every_parser_refuses_abbreviations():
    parser = build_parser()
    subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert parser.allow_abbrev is False
    assert {name: p.allow_abbrev for name, p in subs.choices.items()} == {name: False for name in subs.choices}


def test_a_subcommand_error_shows_that_subcommands_usage(capsys):
    code, _, err = cli(capsys, "run", "paper", "--sett", "posture.mu_x=2")
    assert code == EXIT_USAGE
    assert err.startswith("usage: cosim run ") and "unrecognized arguments: --sett" in err


def test_an_event_value_that_starts_with_a_minus_is_a_value(capsys, fmu_dir):
    code, _, err = cli(capsys, "run", "paper", "--no-log", "--event", "-1:plant.payload_mass=0.1", "--fmu-dir", fmu_dir)
    assert code == EXIT_USAGE
    assert "--event '-1:plant.payload_mass=0.1' must be TIME[+RAMP]:NAME=VALUE" in err
    assert "expected one argument" not in err


def test_version(capsys):
    from importlib.metadata import version

    code, out, _ = cli(capsys, "--version")
    assert code == 0 and out.strip() == f"cosim {version('quadcopter-cosim')}"


def test_every_argument_has_help():
    parser = build_parser()
    subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = [
        f"{name} {a.dest}"
        for name, p in subs.choices.items()
        for a in p._actions
        if a.help is None and a.dest != "help"
    ]
    assert missing == []


def test_event_problems_of_a_scenario_file_name_the_file(fmu_dir, capsys, tmp_path):
    scenario = tmp_path / "faulty.toml"
    scenario.write_text('name = "faulty"\nstop_time = 0.1\n\n[[events]]\ntime = 0.05\nset = { "plant.nosuch" = 1.0 }\n')
    code, _, err = cli(capsys, "run", scenario, "--no-log", "--fmu-dir", fmu_dir)
    assert code == EXIT_USAGE
    assert f"cosim: {scenario}:4: events[0]: instance 'plant' has no variable 'nosuch'" in err, err


def test_the_readme_command_line_reference_is_the_parsers():
    from pathlib import Path

    from cosim.cli import reference

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    section = readme.split("## Command line\n\n", 1)[1]
    assert section.startswith("```\n" + reference() + "```\n")
