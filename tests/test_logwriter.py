"""The log writer process (cosim.log.writer) against the recorder's inline path, on the real FMUs.

The new path must write the log the inline path writes, message for message; a writer that
dies must stop the run (exit 1) with a finished log of what it had written; a writer that
falls behind must make the simulation wait, with the memory between them bounded by the ring.
Counts and bytes are asserted, never durations.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader

from cosim.core.master import Observer
from cosim.log.files import partial_path
from cosim.log.reader import summary_info
from cosim.log.recorder import LogWriterDied, McapRecorder, RecorderError
from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

from .test_cli import COSIM

STOP = 3.0
SMALL_RING = 64 * 1024  # wraps about 40 times in 3 s of the paper's signals


def _scenario():
    """The motor-fault scenario, 3 s, its fault moved to 1.5 s (so /events is written too)."""
    sc = load_scenario("paper-motor-fault")
    sc = dataclasses.replace(sc, events=tuple(dataclasses.replace(e, time=1.5) for e in sc.events))
    return with_overrides(sc, stop_time=STOP)


def _messages(path):
    """Every message in file order: (topic, schema name, log_time, publish_time, sequence, data)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        out = [
            (ch.topic, sc.name if sc else "", m.log_time, m.publish_time, m.sequence, m.data)
            for sc, ch, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = [(r.name, r.metadata) for r in reader.iter_metadata()]
    return out, metadata


def _topics(messages) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in messages:
        counts[m[0]] = counts.get(m[0], 0) + 1
    return counts


@pytest.fixture(scope="module")
def inline_log(fmu_dir, tmp_path_factory):
    """The old path: every message encoded and written in the simulation's loop."""
    log = tmp_path_factory.mktemp("inline") / "inline.mcap"
    r = run_scenario(_scenario(), log=log, fmu_dir=fmu_dir, log_writer="inline")
    assert r.summary["log_writer"] == {"mode": "inline"}
    return log, r.summary


@pytest.mark.parametrize("ring", [None, SMALL_RING], ids=["default-ring", "small-ring"])
def test_the_writer_process_writes_the_inline_log_message_for_message(fmu_dir, tmp_path, inline_log, ring):
    ref_log, ref_summary = inline_log
    log = tmp_path / "process.mcap"
    r = run_scenario(_scenario(), log=log, fmu_dir=fmu_dir, log_writer="process", log_buffer=ring)
    stats = r.summary["log_writer"]
    assert stats["mode"] == "process"  # not the inline path compared with itself
    if ring is not None:
        assert stats["buffer_bytes"] == ring
    assert 0 < stats["max_backlog_bytes"] <= stats["buffer_bytes"]
    ref, ref_meta = _messages(ref_log)
    new, new_meta = _messages(log)
    counts = _topics(ref)
    assert counts["/plant/outputs"] == counts["/plant/inputs"] == 3001
    assert counts["/attitude/outputs"] == 1501 and counts["/trajectory/outputs"] == 301
    assert counts["/events"] == 1 and counts["/tf"] == 151 and counts["/scene"] == 151
    assert _topics(new) == counts
    assert len(new) == len(ref) == r.summary["log_messages"] == ref_summary["log_messages"]
    for i, (a, b) in enumerate(zip(new, ref)):
        assert a == b, f"message {i} differs: {a[:5]} != {b[:5]}"
    assert new_meta == ref_meta and new_meta[0][1]["scenario"] == "paper-motor-fault"
    # the same chunks too (a chunk per simulated second, same compression): the same bytes
    assert log.read_bytes() == ref_log.read_bytes()
    info = summary_info(log)
    assert info["complete"] and info["end_ns"] == 3_000_000_000


def _recorder(ex) -> McapRecorder:
    return next(o for o in ex.observers if isinstance(o, McapRecorder))


class _KillWriterAt(Observer):
    """Kills the recorder's writer process once simulated time reaches ``t_ns``."""

    def __init__(self, t_ns: int):
        self.t_ns, self.killed, self.recorder = t_ns, None, None

    def advanced(self, ex, t_ns):
        if self.killed is None and t_ns - ex.start_ns >= self.t_ns:
            self.recorder = _recorder(ex)
            rw = self.recorder._rw
            rw.publish()  # let the writer catch up first, so that it has closed the chunk of 2 s
            while rw.R < rw.published:
                rw._receive(block=True)
            os.kill(rw.pid, signal.SIGKILL)
            rw.proc.wait()
            self.killed = t_ns - ex.start_ns

    def finish(self, ex, error):
        self.stopped_at = ex.time_ns - ex.start_ns


def test_a_killed_writer_stops_the_run_and_leaves_a_finished_prefix_of_the_log(fmu_dir, tmp_path, inline_log):
    """In process: the writer is killed at t = 2 s; what the log holds is the inline log's start."""
    log = tmp_path / "killed.mcap"
    killer = _KillWriterAt(2_000_000_000)
    with pytest.raises(LogWriterDied, match=r"log writer \(process \d+\) ended: killed by SIGKILL"):
        run_scenario(_scenario(), log=log, fmu_dir=fmu_dir, log_writer="process", extra_observers=[killer])
    rec = killer.recorder
    assert killer.killed == 2_000_000_000
    assert killer.stopped_at < 3_000_000_000  # the run stopped, it did not go on without its log
    assert rec.committed and log.exists() and not partial_path(log).exists()
    info = summary_info(log)
    assert info["complete"]
    got, _ = _messages(log)
    ref, _ = _messages(inline_log[0])
    *body, note = got
    assert note[0] == "/log" and b"killed by SIGKILL" in note[5] and b"finished by the recorder" in note[5]
    assert rec.messages == len(got)
    # the writer closed a chunk each simulated second: the first two seconds are there
    assert _topics(body)["/plant/outputs"] >= 2000
    ref_by_topic: dict[str, list] = {}
    for m in ref:
        ref_by_topic.setdefault(m[0], []).append(m)
    by_topic: dict[str, list] = {}
    for m in body:
        by_topic.setdefault(m[0], []).append(m)
    assert by_topic.keys() == ref_by_topic.keys()
    for topic, ms in by_topic.items():
        if topic == "/log":
            continue  # the inline log's last /log line says how its run ended
        assert ms == ref_by_topic[topic][: len(ms)], topic


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def test_a_killed_writer_makes_cosim_run_exit_1_with_a_finished_log(fmu_dir, tmp_path):
    log = tmp_path / "run.mcap"
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    p = subprocess.Popen(
        [*COSIM, "run", "paper", "--out", str(log), "--no-plot"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        partial = partial_path(log)
        for _ in range(1200):  # the writer has closed a few chunks (polled; no time is asserted)
            if partial.exists() and partial.stat().st_size > 1_000_000:
                break
            time.sleep(0.05)
        writers = [c for c in _children(p.pid) if b"cosim.log.writer" in open(f"/proc/{c}/cmdline", "rb").read()]
        assert len(writers) == 1, writers
        os.kill(writers[0], signal.SIGKILL)
        out, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 1, err
    assert "the log writer" in err and "killed by SIGKILL" in err and "Traceback" not in err
    assert f"the log {log} is finished" in err
    info = summary_info(log)
    assert info["complete"] and not partial_path(log).exists()
    assert info["topics"]["/plant/outputs"] >= 2001
    with open(log, "rb") as f:  # every plant sample up to the last one kept, none missing
        times = [m.log_time for _, ch, m in make_reader(f).iter_messages(topics=["/plant/outputs"])]
    assert times == [k * 1_000_000 for k in range(len(times))]


class _StopWriter(Observer):
    """Stops the writer process (SIGSTOP) before the run; a thread resumes it once the simulation
    has waited for it, so the ring must have filled up."""

    def __init__(self):
        self.resumed_after_waits = None
        self.recorder = None

    def start(self, ex):  # after the recorder's start: the writer has its plan
        self.recorder = _recorder(ex)
        rw = self.recorder._rw
        os.kill(rw.pid, signal.SIGSTOP)

        def resume():
            for _ in range(20000):
                if rw.waits >= 1:
                    break
                time.sleep(0.005)
            self.resumed_after_waits = rw.waits
            os.kill(rw.pid, signal.SIGCONT)

        threading.Thread(target=resume, daemon=True).start()


def test_a_writer_that_falls_behind_makes_the_simulation_wait_with_bounded_memory(fmu_dir, tmp_path, inline_log):
    log = tmp_path / "slow.mcap"
    stopper = _StopWriter()
    r = run_scenario(
        _scenario(), log=log, fmu_dir=fmu_dir, log_writer="process", log_buffer=SMALL_RING, extra_observers=[stopper]
    )
    stats = r.summary["log_writer"]
    assert stopper.resumed_after_waits == 1  # the simulation stopped at a full ring...
    assert stats["waits"] >= 1
    # ...and never had more in flight than the ring holds (3 s of records are 40 times that)
    assert stats["buffer_bytes"] == SMALL_RING and 0.5 * SMALL_RING < stats["max_backlog_bytes"] <= SMALL_RING
    got, _ = _messages(log)
    ref, _ = _messages(inline_log[0])
    assert _topics(got) == _topics(ref)  # nothing dropped
    assert got == ref


class _Poison(Observer):
    """Hands the recorder a NaN for one attitude output at t = 1 s (before it samples), and
    puts the value back after it (``restore``): the simulation itself never sees it."""

    def __init__(self):
        self.saved = None
        self.restore = _Restore(self)

    def sample(self, ex, slot, t_ns):
        if slot.name == "attitude" and t_ns - ex.start_ns == 1_000_000_000:
            self.saved = (slot, float(slot.outputs[0]))
            slot.outputs[0] = float("nan")


class _Restore(Observer):
    def __init__(self, poison):
        self.poison = poison

    def sample(self, ex, slot, t_ns):
        if self.poison.saved is not None and self.poison.saved[0] is slot:
            slot.outputs[0] = self.poison.saved[1]
            self.poison.saved = None


@pytest.mark.parametrize("mode", ["inline", "process"])
def test_a_value_the_writer_refuses_stops_the_run_with_a_finished_log(fmu_dir, tmp_path, mode):
    """A non-finite value is refused where it is encoded (the writer process or the loop): the
    run stops with that error, the log is finished with everything before it."""
    from cosim.core.master import Execution
    from cosim.scenario.resolve import resolve_system

    sc = with_overrides(load_scenario("paper"), stop_time=2.0)
    log = tmp_path / "nan.mcap"
    rec = McapRecorder(log, writer=mode)
    poison = _Poison()
    observers = [poison, rec, poison.restore]
    ex = Execution(resolve_system(sc, fmu_dir), stop_time=2.0, parameters=sc.parameters, observers=observers)
    try:
        with pytest.raises(RecorderError, match=r"non-finite value of /attitude/outputs field \w+ at t = 1 s"):
            ex.run()
    finally:
        ex.close()
    assert rec.mode == mode and rec.committed
    info = summary_info(log)
    assert info["complete"]
    with open(log, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/attitude/outputs"])]
    with open(log, "rb") as f:
        logs = [json.loads(m.data)["message"] for _, _, m in make_reader(f).iter_messages(topics=["/log"])]
    assert times[-1] == 998_000_000 and len(times) == 500  # everything before the refused value
    assert "RecorderError: non-finite value of /attitude/outputs" in logs[-1]


def test_a_bad_writer_mode_is_refused():
    with pytest.raises(ValueError, match="log writer 'threads'"):
        McapRecorder(None, writer="threads")


_PROMPT_WRITER = """
import sys, time
from cosim.log.ring import WriterProcess
from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

send = WriterProcess._send

def send_then_wait_for_the_reply(self, data):
    n = send(self, data)
    time.sleep(0.2)  # the writer answers before the hand-over reads its socket
    return n

WriterProcess._send = send_then_wait_for_the_reply
run_scenario(with_overrides(load_scenario("paper"), stop_time=0.05), log=sys.argv[1], fmu_dir=sys.argv[2])
"""


def test_a_reply_taken_with_the_last_hand_over_ends_the_wait_for_the_writer(tmp_path, fmu_dir):
    """The writer's acknowledgement of the run's last position may arrive while that position is
    handed over, and be taken there: the wait for the writer then ends (it waited for a reply that
    would never come, and a short run hung)."""
    log = tmp_path / "prompt.mcap"
    try:
        r = subprocess.run(
            [sys.executable, "-c", _PROMPT_WRITER, str(log), str(fmu_dir)], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the run waited for a reply the writer had already given")
    assert r.returncode == 0, r.stderr
    assert summary_info(log)["complete"]
