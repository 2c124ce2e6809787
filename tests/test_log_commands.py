"""The commands that read a log (info, plot, recover, replay) given what they cannot read: a FIFO,
a bad ``COSIM_MAX_CHUNK``, a log whose times replay cannot wait for. Each says what is wrong and
what would be right, exit 2, no traceback, and never blocks.
"""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from .test_cli import COSIM

#: Every command that reads a log, with the options that keep it inside tmp_path and quick.
READERS = {
    "info": [],
    "plot": ["--out", "{tmp}/figs"],
    "recover": ["--out", "{tmp}/out.mcap"],
    "replay": ["--port", "0", "--wait", "0", "--linger", "0", "--speed", "1e6"],
}


def _cosim(*args, env=None, timeout=120):
    """The command line in a subprocess; a command that hangs is a failure, not a stuck suite."""
    full = dict(os.environ, **(env or {}))
    try:
        return subprocess.run([*COSIM, *map(str, args)], capture_output=True, text=True, env=full, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"cosim {' '.join(map(str, args))} did not return within {timeout} s")


def _args(command: str, tmp) -> list[str]:
    return [a.format(tmp=tmp) for a in READERS[command]]


def _write_log(path, times_ns, topics=("/plant/outputs",), field="x") -> None:
    """A finished JSON log: at each time, message ``{field: i}`` (the time's index) on every topic."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        schema = json.dumps({"type": "object", "properties": {field: {"type": "number"}}}).encode()
        sid = w.register_schema("s", "jsonschema", schema)
        channels = [w.register_channel(t, "json", sid) for t in topics]
        for i, t in enumerate(times_ns):
            for ch in channels:
                w.add_message(ch, t, json.dumps({field: float(i)}).encode(), t)
        w.finish()


def _needs(command: str) -> None:
    if command == "replay":
        pytest.importorskip("foxglove")


@pytest.mark.parametrize("command", sorted(READERS))
def test_a_fifo_where_a_log_is_expected_is_named_as_such(tmp_path, command):
    _needs(command)
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    r = _cosim(command, fifo, *_args(command, tmp_path), timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "is a FIFO, not a regular file" in r.stderr and "seek" in r.stderr, r.stderr
    assert "not seekable" not in r.stderr and "no such file" not in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "value", ["abc", pytest.param("-1", marks=pytest.mark.slow), pytest.param("1.5Q", marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("command", sorted(READERS))
def test_a_bad_chunk_cap_is_exit_2_naming_the_variable(tmp_path, command, value):
    _needs(command)
    log = tmp_path / "ok.mcap"
    _write_log(log, [0, 10_000_000])
    r = _cosim(command, log, *_args(command, tmp_path), env={"COSIM_MAX_CHUNK": value})
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert f"COSIM_MAX_CHUNK={value!r} is not a size" in r.stderr and "0 for no cap" in r.stderr, r.stderr
    assert "damaged" not in (r.stdout + r.stderr).lower() and "Traceback" not in r.stderr
    assert not (tmp_path / "out.mcap").exists()


def test_a_good_chunk_cap_is_taken(tmp_path):
    log = tmp_path / "ok.mcap"
    _write_log(log, [0, 10_000_000])
    for value in ("64M", "0", "1000000"):
        r = _cosim("info", log, env={"COSIM_MAX_CHUNK": value})
        assert r.returncode == 0, (value, r.stdout, r.stderr)


@pytest.mark.parametrize("far", [2**63, 2**64 - 1])
def test_replay_refuses_a_log_whose_times_it_cannot_wait_for(tmp_path, far):
    """A message at t = 2^63 ns (292 years) waited for ever; now refused before serving."""
    pytest.importorskip("foxglove")
    log = tmp_path / "far.mcap"
    _write_log(log, [0, far])
    r = _cosim("replay", log, "--port", "0", "--wait", "0", "--linger", "0", timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "cannot wait" in r.stderr and "--speed" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_replay_of_a_log_with_ordinary_times_goes_on(tmp_path):
    pytest.importorskip("foxglove")
    log = tmp_path / "ok.mcap"
    _write_log(log, [0, 10_000_000])
    r = _cosim("replay", log, *_args("replay", tmp_path))
    assert r.returncode == 0 and "replayed 2 messages" in r.stdout, r.stdout + r.stderr


def _write_channels(path, topics, n=3) -> None:
    _write_log(path, [i * 10_000_000 for i in range(n)], topics)


def test_plot_refuses_more_channels_than_its_cap_before_reading_them(tmp_path):
    """A log of 20,000 channels drew for minutes into gigabytes: the cap (default 100 figures)
    refuses it at once, naming the variable that raises it; nothing is written."""
    log = tmp_path / "many.mcap"
    _write_channels(log, [f"/i{k}/outputs" for k in range(20_000)], n=1)
    r = _cosim("plot", log, "--out", tmp_path / "figs")
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "20000 /<instance>/outputs channels" in r.stderr and "COSIM_PLOT_MAX_CHANNELS" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "figs").exists()


@pytest.mark.slow  # the default cap is refused in the quick set
def test_plot_channel_cap_is_taken_from_the_environment(tmp_path):
    log = tmp_path / "five.mcap"
    _write_channels(log, [f"/i{k}/outputs" for k in range(5)])
    r = _cosim("plot", log, "--out", tmp_path / "a", env={"COSIM_PLOT_MAX_CHANNELS": "4"})
    assert r.returncode == 2 and "5 /<instance>/outputs channels" in r.stderr and "at most 4" in r.stderr, r.stderr
    r = _cosim("plot", log, "--out", tmp_path / "b", env={"COSIM_PLOT_MAX_CHANNELS": "5"})
    assert r.returncode == 0 and len(list((tmp_path / "b").glob("*.png"))) == 5, r.stderr
    for bad in ("many", "-3"):
        r = _cosim("plot", log, "--out", tmp_path / "c", env={"COSIM_PLOT_MAX_CHANNELS": bad})
        assert r.returncode == 2 and f"COSIM_PLOT_MAX_CHANNELS={bad!r}" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr


@pytest.mark.parametrize("where", ["topic", "field"])
def test_plot_refuses_a_name_longer_than_its_cap(tmp_path, where):
    """A 1 MiB topic name drew for over a minute; now refused, the message short (the name cut)."""
    huge = "a" * (1 << 20)
    topic = f"/{huge}/outputs" if where == "topic" else "/plant0/outputs"
    field = huge if where == "field" else "x"
    log = tmp_path / "long.mcap"
    _write_log(log, [0], (topic,), field)
    r = _cosim("plot", log, "--out", tmp_path / "figs")
    n = len(topic if where == "topic" else field)
    assert r.returncode == 2 and "COSIM_PLOT_MAX_NAME" in r.stderr and f"{n} characters" in r.stderr, r.stderr[:3000]
    assert len(r.stderr) < 2000 and not (tmp_path / "figs").exists()


def test_plot_into_a_file_suggests_another_folder_not_an_option_it_lacks(tmp_path):
    log = tmp_path / "ok.mcap"
    _write_log(log, [0, 10_000_000])
    blocker = tmp_path / "figs"
    blocker.write_text("a file where the figures would go")
    r = _cosim("plot", log, "--out", blocker)
    assert r.returncode == 2 and "is not a folder" in r.stderr, r.stderr
    assert "--no-plot" not in r.stderr and "--out" in r.stderr, r.stderr
    assert blocker.read_text() == "a file where the figures would go"
