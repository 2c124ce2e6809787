"""Watching a flight: the live view and replay over WebSocket, real-time pacing, the layout, the scene.

A real client (``websockets``) connects on loopback to ``cosim run paper --live`` and to
``cosim replay``, subscribes to ``/plant/outputs`` as a viewer does (advertise -> subscribe) and
decodes the binary frames of the protocol: MessageData (opcode 1: u32 subscription id, u64
log time, payload) and Time (opcode 2: u64 time), all little-endian.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import queue
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from .helpers import require  # noqa: E402

require("foxglove", "the live view needs foxglove-sdk: pip install -e '.[test]'")
ws_client = require("websockets.sync.client", "the tests' WebSocket client needs websockets: pip install -e '.[test]'")

from websockets.exceptions import ConnectionClosed, InvalidHandshake  # noqa: E402

from cosim.commands.replay import register as add_cli  # noqa: E402
from cosim.live import LiveSink, RealtimePacer, replay  # noqa: E402
from cosim.log import foxglove as fx  # noqa: E402
from cosim.log.reader import read_topics, summary_info  # noqa: E402

LAYOUT_PATH = Path(__file__).resolve().parents[1] / "cosim" / "layouts" / "quadcopter.json"
MS = 1_000_000
SUBPROTOCOL = "foxglove.sdk.v1"
CLI = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())"]


def _command(argv: list[str]) -> list[str]:
    return CLI + argv


@pytest.fixture(scope="module")
def short_log(fmu_dir, tmp_path_factory):
    """A 2 s paper log written in-process by run_scenario: its path."""
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario, with_overrides

    log = tmp_path_factory.mktemp("live") / "paper2.mcap"
    run_scenario(with_overrides(load_scenario("paper"), sets=[], stop_time=2.0), log=log, fmu_dir=fmu_dir)
    return log


# ------------------------------------------------------------------------------------------------
# A subprocess serving on a port it prints, and a viewer-like client
# ------------------------------------------------------------------------------------------------


class _Served:
    """A command running in a subprocess; its stderr is read by a thread (port, messages)."""

    def __init__(self, argv: list[str], cwd: Path):
        self.proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def port(self, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
            if m:
                return int(m.group(1))
        self.kill()
        raise AssertionError("no server address on stderr:\n" + "".join(self.stderr))

    def wait(self, timeout: float) -> tuple[int, str]:
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError("the command did not end:\n" + "".join(self.stderr)) from None
        return self.proc.returncode, out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


def _watch(port: int, topic: str, timeout: float, until_ns: int | None = None) -> dict:
    """Connect like a viewer, subscribe to ``topic``; collect until the server closes or ``timeout``.

    With ``until_ns`` the client leaves (which ends the server's linger) once it has a message
    and a time broadcast at or after ``until_ns``.
    """
    url = f"ws://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = ws_client.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None)
            break
        except (OSError, InvalidHandshake, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    seen: dict = {"subprotocol": ws.subprotocol, "info": None, "channel": None, "messages": [], "times": []}
    sub_id = 7
    with ws:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                frame = ws.recv(timeout=left)
            except (TimeoutError, ConnectionClosed):
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    seen["info"] = msg
                elif msg["op"] == "status" and "unknown channel" in msg.get("message", "").lower() and seen["channel"]:
                    # foxglove-sdk can advertise a channel created while the client is connected
                    # before it knows it itself, and refuse the subscription: subscribe again
                    time.sleep(0.05)
                    sub = {"id": sub_id, "channelId": seen["channel"]["id"]}
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
                elif msg["op"] == "advertise" and seen["channel"] is None:
                    for ch in msg["channels"]:
                        if ch["topic"] == topic:
                            seen["channel"] = ch
                            ws.send(
                                json.dumps(
                                    {"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": ch["id"]}]}
                                )
                            )
            elif frame[0] == 1:
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                assert sid == sub_id
                seen["messages"].append((log_time, bytes(frame[13:])))
            elif frame[0] == 2:
                seen["times"].append(struct.unpack_from("<Q", frame, 1)[0])
            if (
                until_ns is not None
                and seen["messages"]
                and seen["times"]
                and seen["messages"][-1][0] >= until_ns
                and seen["times"][-1] >= until_ns
            ):
                break
    return seen


def _check_sim_time(seen: dict, stop_ns: int) -> list[int]:
    """Message timestamps are simulation time: from about 0, 1 ms apart, up to the stop time."""
    assert seen["subprotocol"] == SUBPROTOCOL
    assert "time" in seen["info"]["capabilities"]
    ch = seen["channel"]
    assert ch is not None, "/plant/outputs was not advertised"
    assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
    assert ch["schemaName"] == "cosim.plant.outputs"
    assert {"x", "y", "z", "phi", "theta", "psi", "f1"} <= set(json.loads(ch["schema"])["properties"])
    times = [t for t, _ in seen["messages"]]
    assert len(times) > stop_ns // MS // 2, f"only {len(times)} messages"
    assert times[0] <= 10 * MS, times[:3]  # near 0, not the wall clock (~1.7e18 ns)
    assert times[-1] <= stop_ns
    steps = {b - a for a, b in zip(times, times[1:], strict=False)}
    assert all(s > 0 and s % MS == 0 for s in steps), sorted(steps)[:5]
    assert MS in steps
    # time broadcasts: simulation time too, never backwards, reaching the end of the messages
    assert seen["times"], "no Time message although the server advertises the time capability"
    assert all(0 <= t <= stop_ns for t in seen["times"])
    assert seen["times"] == sorted(seen["times"])
    assert max(seen["times"]) >= times[-1] - 20 * MS
    return times


# ------------------------------------------------------------------------------------------------
# cosim run paper --live
# ------------------------------------------------------------------------------------------------


def test_run_live_streams_simulation_time(fmu_dir, tmp_path):
    log = tmp_path / "live.mcap"
    argv = [
        "run",
        "paper",
        "--live",
        "--realtime",  # paced as a viewer watches it: no message may be dropped, even under load
        "--port",
        "0",
        "--live-wait",
        "30",
        "--live-linger",
        "30",
        "--stop-time",
        "2",
        "--out",
        str(log),
        "--fmu-dir",
        str(fmu_dir),
        "--no-plot",
        "--json",
    ]
    served = _Served(_command(argv), tmp_path)
    try:
        port = served.port(timeout=30)
        seen = _watch(port, "/plant/outputs", timeout=40, until_ns=2000 * MS)
        code, out = served.wait(timeout=30)
    finally:
        served.kill()
    assert code == 0, "".join(served.stderr)
    if not seen["messages"]:  # what to look at when it happens (seen once under load, not reproduced)
        live = json.loads(out).get("live") if out.strip().startswith("{") else out[-300:]
        pytest.fail(
            f"no message on the subscribed channel {seen['channel'] and seen['channel']['id']}; "
            f"{len(seen['times'])} time broadcasts up to {seen['times'][-1:]}; the run's live report: {live}; "
            f"stderr: {''.join(served.stderr)[-800:]}"
        )
    times = _check_sim_time(seen, 2000 * MS)
    # what the viewer got is what the file got, message for message
    recorded = read_topics(log, ["/plant/outputs"])["/plant/outputs"]
    by_time = {t: json.loads(d) for t, d in seen["messages"]}
    assert len(times) == len(recorded), "the client missed messages"
    for i in (0, len(recorded) // 2, len(recorded) - 1):
        t = round(recorded.t[i] * 1e9)
        assert by_time[t]["z"] == pytest.approx(recorded["z"][i], rel=0, abs=1e-12)
    summary = json.loads(out)
    if "live" in summary:
        assert summary["live"]["messages"] == summary["log_messages"]


# ------------------------------------------------------------------------------------------------
# cosim replay
# ------------------------------------------------------------------------------------------------


def test_replay_serves_a_log_in_simulation_time(short_log, tmp_path):
    argv = ["replay", str(short_log), "--port", "0", "--wait", "30", "--linger", "30", "--speed", "4"]
    served = _Served(_command(argv), tmp_path)
    try:
        port = served.port(timeout=20)
        t0 = time.monotonic()
        seen = _watch(port, "/plant/outputs", timeout=30, until_ns=2000 * MS)
        wall = time.monotonic() - t0
        code, out = served.wait(timeout=20)
    finally:
        served.kill()
    assert code == 0, "".join(served.stderr)
    times = _check_sim_time(seen, 2000 * MS)
    assert len(times) == summary_info(short_log)["topics"]["/plant/outputs"]
    assert wall >= 0.4  # paced: 2 s of log at speed 4
    assert re.match(r"replayed \d+ messages", out)


def _replay_parser():
    p = argparse.ArgumentParser()
    add_cli(p.add_subparsers(dest="command", required=True))
    return p


def test_replay_refuses_missing_or_invalid_files(tmp_path, capsys):
    p = _replay_parser()
    args = p.parse_args(["replay", str(tmp_path / "nothing.mcap"), "--port", "0", "--wait", "0"])
    assert args.func(args) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a log")
    args = p.parse_args(["replay", str(bad), "--port", "0", "--wait", "0"])
    assert args.func(args) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        p.parse_args(["replay", str(bad), "--speed", "0"])


class _FakeSink:
    """The sink interface replay() uses, recording what it gets."""

    def __init__(self):
        self.channels: list[str] = []
        self.messages: list[tuple[str, int]] = []
        self.rewinds = 0
        self.finished = False

    def start(self, profile="", library=""):
        pass

    def register_schema(self, name, encoding, data):
        return 1

    def register_channel(self, topic, message_encoding, schema_id):
        self.channels.append(topic)
        return len(self.channels)

    def add_message(self, channel_id, log_time, data, publish_time):
        self.messages.append((self.channels[channel_id - 1], log_time))

    def wait_for_client(self, timeout=None):
        return True

    def flush(self):
        pass

    def rewind(self):
        self.rewinds += 1

    def finish(self):
        self.finished = True


def test_replay_finished_and_unfinished_logs(short_log, tmp_path):
    info = summary_info(short_log)
    sink = _FakeSink()
    result = replay(short_log, sink, speed=1e6)
    assert result.complete and result.passes == 1 and sink.finished
    assert result.messages == sum(info["topics"].values()) == len(sink.messages)
    assert set(sink.channels) == set(info["topics"])
    times = [t for _, t in sink.messages]
    assert times == sorted(times) and times[0] == 0 and result.log_s == pytest.approx(2.0)

    # a run killed mid-way: no summary, the last chunk cut; what streaming reads is replayed
    cut = tmp_path / "cut.mcap"
    data = short_log.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.7)])
    sink = _FakeSink()
    result = replay(cut, sink, speed=1e6)
    assert not result.complete
    assert 0 < result.messages < sum(info["topics"].values())
    assert "/plant/outputs" in sink.channels

    # --loop plays again after telling the viewers to reset
    stop = threading.Event()
    sink = _FakeSink()
    original = sink.rewind
    sink.rewind = lambda: (original(), stop.set() if sink.rewinds >= 2 else None)
    result = replay(short_log, sink, speed=1e6, loop=True, stop=stop)
    assert result.passes >= 2 and sink.rewinds >= 2


def test_replay_stops_on_a_stop_request(short_log):
    from cosim.core import master

    if not hasattr(master, "request_stop"):
        pytest.skip("the master has no stop requests")
    master.request_stop("SIGINT")
    try:
        sink = _FakeSink()
        result = replay(short_log, sink, speed=1.0, loop=True)  # would loop forever
    finally:
        master.clear_stop_request()
    assert result.passes == 1 and result.messages == 0 and sink.finished


# ------------------------------------------------------------------------------------------------
# The sink and the pacer in-process
# ------------------------------------------------------------------------------------------------


def test_live_sink_in_process():
    with LiveSink("127.0.0.1", 0, wait=0) as sink:
        assert sink.port > 0 and sink.url == f"ws://127.0.0.1:{sink.port}"
        sink.start(profile="", library="test")
        sid = sink.register_schema(
            "cosim.plant.outputs", "jsonschema", b'{"type":"object","properties":{"z":{"type":"number"}}}'
        )
        cid = sink.register_channel("/plant/outputs", "json", sid)
        raw = sink.register_channel("/raw", "protobuf", 0)  # no schema: cannot be advertised
        results: dict = {}
        watcher = threading.Thread(
            target=lambda: results.update(_watch(sink.port, "/plant/outputs", timeout=20, until_ns=199 * MS))
        )
        watcher.start()
        assert sink.wait_for_client(timeout=5)
        for i in range(200):
            sink.add_message(cid, i * MS, b'{"z":%d}' % i, i * MS)
            sink.add_message(raw, i * MS, b"\x00", i * MS)
        sink.finish()
        sink.close(linger=20)  # until the client has everything and leaves
        watcher.join(timeout=20)
    assert sink.skipped_topics == ["/raw"] and sink.messages == 200 and sink.clients == 1
    assert [t for t, _ in results["messages"]] == [i * MS for i in range(200)]
    assert results["times"][-1] == 199 * MS
    with pytest.raises(ValueError):
        LiveSink("127.0.0.1", 0, wait=-1)


class _Clock:
    def __init__(self):
        self.now = 100.0
        self.slept = 0.0

    def __call__(self):
        return self.now

    def sleep(self, dt):
        self.slept += dt
        self.now += dt


class _Ex:
    start_ns = 0


def test_realtime_pacer_sleeps_ahead_and_reports_falling_behind():
    clock = _Clock()
    pacer = RealtimePacer(clock=clock, sleep=clock.sleep, interval=0.02, tolerance=0.1)
    pacer.start(_Ex())
    for n in range(0, 1001):  # 1 s simulated in 1 ms samples, computed instantly: it must sleep
        pacer.sample(_Ex(), None, n * MS)
    pacer.finish(_Ex(), None)
    r = pacer.report()
    assert r["kept_up"] and r["behind_s"] == 0 and pacer.warning() is None
    assert clock.slept == pytest.approx(1.0, abs=0.021)
    assert r["wall_s"] == pytest.approx(r["sim_s"], abs=0.021)

    # a run at half real time: every 0.1 s of simulation takes 0.2 s
    clock = _Clock()
    pacer = RealtimePacer(clock=clock, sleep=clock.sleep, interval=0.1, tolerance=0.1)
    pacer.start(_Ex())
    for n in range(0, 21):
        pacer.advanced(_Ex(), n * 100 * MS)
        clock.now += 0.2
    pacer.finish(_Ex(), None)
    r = pacer.report()
    assert not r["kept_up"] and r["late"] > 0 and r["behind_s"] > 0.5
    assert clock.slept == 0
    assert "could not keep up" in pacer.warning()
    with pytest.raises(ValueError):
        RealtimePacer(speed=0)


def test_realtime_run_takes_wall_time(fmu_dir):
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario, with_overrides

    pacer = RealtimePacer(speed=2.0)
    scenario = with_overrides(load_scenario("paper"), sets=[], stop_time=1.0)
    result = run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[pacer])
    r = pacer.report()
    assert r["sim_s"] == pytest.approx(1.0, abs=0.01)
    assert r["wall_s"] >= 0.45 and result.summary["wall_s"] >= 0.45  # 1 s at twice real time
    if r["kept_up"]:
        assert r["wall_s"] < 0.5 + 0.2


# ------------------------------------------------------------------------------------------------
# The layout and the 3D scene, checked against a real log
# ------------------------------------------------------------------------------------------------


def _plot_fields(layout: dict) -> dict[str, set[str]]:
    fields: dict[str, set[str]] = {}
    for key, cfg in layout["configById"].items():
        if key.startswith("Plot!"):
            for p in cfg["paths"]:
                topic, _, field = p["value"].partition(".")
                fields.setdefault(topic, set()).add(field)
    return fields


def test_layout_names_only_topics_and_fields_of_a_real_log(short_log):
    layout = json.loads(LAYOUT_PATH.read_text())
    info = summary_info(short_log)
    topics = fx.layout_topics(layout)
    assert topics <= set(info["topics"]), topics - set(info["topics"])
    assert all(info["topics"][t] > 0 for t in topics)
    series = read_topics(short_log)
    for topic, fields in _plot_fields(layout).items():
        assert fields <= set(series[topic].fields), (topic, fields - set(series[topic].fields))

    three_d = [cfg for key, cfg in layout["configById"].items() if key.startswith("3D!")]
    assert len(three_d) == 1
    panel = three_d[0]
    assert panel["followTf"] == "base_link" and panel["followMode"] in ("follow-pose", "follow-position")
    for topic in ("/scene", "/path/flown", "/path/desired"):
        assert panel["topics"][topic]["visible"] is True
    assert info["schemas"]["/scene"] == "foxglove.SceneUpdate"
    assert info["schemas"]["/path/flown"] == info["schemas"]["/path/desired"] == "foxglove.PosesInFrame"
    assert info["schemas"]["/tf"] == "foxglove.FrameTransform"

    plotted = _plot_fields(layout)
    assert {"x", "y", "z", "phi", "theta", "psi"} <= plotted["/plant/outputs"]  # position, attitude
    assert {"x_d", "y_d", "z_d"} <= plotted["/trajectory/outputs"]  # reference
    assert {"phi_d", "theta_d", "psi_d", "r_x", "r_y", "r_z"} <= plotted["/posture/outputs"]  # errors r = -K e
    assert {"w1", "w2", "w3", "w4"} <= plotted["/attitude/outputs"]  # rotor speeds


def test_scene_has_thrust_arrows_and_desired_attitude(short_log):
    from mcap.reader import make_reader

    plant = read_topics(short_log, ["/plant/outputs"])["/plant/outputs"]
    assert {"f1", "f2", "f3", "f4"} <= set(plant.fields)
    thrust = {round(t * 1e9): [plant[f"f{i}"][k] for i in range(1, 5)] for k, t in enumerate(plant.t)}
    n = 0
    with open(short_log, "rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=["/scene"]):
            scene = json.loads(m.data)
            entities = {e["id"]: e for e in scene["entities"]}
            assert set(entities) == {"airframe", "desired_attitude"}
            arrows = entities["airframe"]["arrows"]
            assert len(arrows) == 4
            lengths = [a["shaft_length"] + a["head_length"] for a in arrows]
            # 0.05 m per newton (airframe_scene's thrust_scale); the recorder draws k w^2 of the
            # commanded speeds (/plant/inputs), which the plant's f1..f4 follow one step later
            for length, f in zip(lengths, thrust[m.log_time], strict=True):
                assert length == pytest.approx(0.05 * f, rel=0.01)
            assert len(entities["desired_attitude"]["arrows"]) == 3
            assert entities["airframe"]["timestamp"] == fx.timestamp(m.log_time)
            n += 1
    assert n > 50
    assert all(math.isfinite(v) for v in thrust[0])


def test_live_options_parse():
    from cosim.commands.replay import add_live_options as add_run_options
    from cosim.commands.replay import live_sinks_and_observers

    p = argparse.ArgumentParser()
    add_run_options(p)
    args = p.parse_args([])
    assert (args.live, args.realtime, args.host, args.port, args.live_wait, args.live_linger) == (
        False,
        False,
        "127.0.0.1",
        8765,
        0.0,
        1.0,
    )
    sinks, observers, close = live_sinks_and_observers(args)
    assert sinks == [] and observers == [] and close() is None
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        p.parse_args(["--port", "70000"])
    args = p.parse_args(["--live", "--realtime", "--port", "0"])
    with contextlib.redirect_stderr(io.StringIO()) as err:
        sinks, observers, close = live_sinks_and_observers(args)
        report = close()
    assert isinstance(sinks[0], LiveSink) and isinstance(observers[0], RealtimePacer)
    assert re.search(r"live view on ws://127\.0\.0\.1:\d+", err.getvalue())
    assert report["url"] == sinks[0].url and report["realtime"]["kept_up"] is True
    assert close() is report


def test_the_wait_for_a_viewer_ends_once_its_subscription_receives_messages():
    """foxglove-sdk reports a subscription before it attaches the client: the wait covers both."""
    sink = LiveSink("127.0.0.1", 0, wait=10, settle=0)
    got: list = []
    try:
        sink.start()
        channel = sink.register_channel("/x", "json", sink.register_schema("s", "jsonschema", b'{"type":"object"}'))

        def viewer():
            with ws_client.connect(f"ws://127.0.0.1:{sink.port}", subprotocols=[SUBPROTOCOL]) as ws:
                while not got:
                    frame = ws.recv(timeout=10)
                    if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                        ch = json.loads(frame)["channels"][0]["id"]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch}]}))
                    elif not isinstance(frame, str) and frame[0] == 1:
                        got.append(bytes(frame[13:]))

        t = threading.Thread(target=viewer)
        t.start()
        assert sink.wait_for_client(10)
        assert sink._channels[channel - 1].has_sinks()  # attached: the first message reaches the viewer
        sink.add_message(channel, 1, b'{"a":1}', 1)
        t.join(10)
    finally:
        sink.close(linger=0)
    assert got == [b'{"a":1}']


# ------------------------------------------------------------------------------------------------
# A viewer that connects as Lichtblick 1.28 does (docs/lichtblick.md)
# ------------------------------------------------------------------------------------------------

#: What Lichtblick 1.28's player offers: ws-protocol's own subprotocol first, the SDK's second.
LICHTBLICK_SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
#: The headers Chromium sends with the player's WebSocket request from its worker (recorded from
#: Chromium 156 through a proxy); websockets adds Host, Upgrade, Connection, the key and version.
CHROMIUM_HEADERS = {
    "Pragma": "no-cache",
    "Cache-Control": "no-cache",
    "Accept-Encoding": "gzip, deflate, br, zstd",
    "Accept-Language": "en-US,en;q=0.9",
}
CHROMIUM_UA = "Mozilla/5.0 (X11; Linux x86_64) AppleWebKit/537.36 (KHTML, like Gecko) Chrome/156.0.0.0 Safari/537.36"


def _live_run(fmu_dir, tmp_path, stop_time: float) -> _Served:
    argv = ["run", "paper", "--live", "--port", "0", "--live-wait", "60", "--live-linger", "2"]
    argv += ["--stop-time", str(stop_time), "--no-log", "--fmu-dir", str(fmu_dir)]
    return _Served(_command(argv), tmp_path)


def _wait_for_channels(port: int, topic: str, timeout: float) -> None:
    """Return once the server advertises ``topic`` (the paths are the last channels of a run).

    A viewer connected while the channels are being created can have a subscription refused
    ("Unknown channel ID"): foxglove-sdk advertises a channel to the clients before it records
    it for them (docs/lichtblick.md). A viewer opened after the run's start does not see that.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10) as probe:
            with contextlib.suppress(TimeoutError, ConnectionClosed):
                while True:
                    frame = probe.recv(timeout=0.5)
                    if isinstance(frame, str) and any(
                        ch["topic"] == topic for ch in json.loads(frame).get("channels", [])
                    ):
                        return
        time.sleep(0.2)
    raise AssertionError(f"{topic} was not advertised within {timeout} s")


def test_a_viewer_that_connects_as_lichtblick_does_is_served_on_its_first_attempt(fmu_dir, tmp_path):
    """One attempt, no retry: Chromium's handshake, then the player's sequence, to the run's end.

    Lichtblick's player raises "Connection failed" on every close of its socket; so the first
    connection must open (101 with a subprotocol it offered), get serverInfo and the channels,
    take one subscription per topic as ws-protocol's client sends them (ids from 0), receive the
    run from its first tick (the run waits for this viewer), and stay open until the run is over.
    """
    served = _live_run(fmu_dir, tmp_path, stop_time=1.0)
    try:
        port = served.port(timeout=60)
        _wait_for_channels(port, "/path/desired", timeout=60)
        ws = ws_client.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=LICHTBLICK_SUBPROTOCOLS,
            origin="http://localhost:8080",
            user_agent_header=CHROMIUM_UA,
            additional_headers=CHROMIUM_HEADERS,
            compression="deflate",  # Chromium offers permessage-deflate; client_max_window_bits
            open_timeout=10,
            max_size=None,
        )
        ops: list[str] = []
        subscriptions: dict[int, str] = {}
        first: dict[str, int] = {}
        last_time = -1
        closed_by = None
        with ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                try:
                    frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
                except ConnectionClosed as e:
                    closed_by = e
                    break
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    ops.append(msg["op"])
                    if msg["op"] == "serverInfo":
                        assert "time" in msg["capabilities"]
                    elif msg["op"] == "advertise":
                        for ch in msg["channels"]:
                            sub = len(subscriptions)
                            subscriptions[sub] = ch["topic"]
                            ws.send(
                                json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]})
                            )
                elif frame[0] == 1:
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    first.setdefault(subscriptions[sub], log_time)
                elif frame[0] == 2:
                    last_time = struct.unpack_from("<Q", frame, 1)[0]
        code, _ = served.wait(timeout=30)
    finally:
        served.kill()
    assert code == 0, "".join(served.stderr)
    assert ops[0] == "serverInfo" and "advertise" in ops, ops
    assert "status" not in ops, "the server refused something the player sent"
    assert {"/plant/outputs", "/tf", "/scene", "/log"} <= set(subscriptions.values())
    assert first["/plant/outputs"] == 0, "the run did not wait for the viewer's first connection"
    assert last_time == 1000 * MS, "the first connection ended before the run did"
    assert closed_by is not None, "the server kept the connection past the run and its linger"
    assert "handshake failed" not in "".join(served.stderr)


#: Lichtblick 1.28's player worker (FoxgloveWebSocketPlayer/worker.ts), in plain JavaScript.
_PLAYER_WORKER = """
let ws;
self.onmessage = (event) => {
  const { type, data } = event.data;
  if (type === "open") {
    ws = new WebSocket(data.wsUrl, data.protocols);
    ws.binaryType = "arraybuffer";
    ws.onerror = () => self.postMessage({ type: "error" });
    ws.onopen = () => self.postMessage({ type: "open", protocol: ws.protocol });
    ws.onclose = (e) => self.postMessage({ type: "close", code: e.code });
    ws.onmessage = (e) => self.postMessage({ type: "message", data: e.data });
  } else if (type === "close") { ws && ws.close(); }
  else if (type === "data") { ws && ws.send(data); }
};
"""
#: The player's side: both subprotocols, give up an opening after 10 s, try again 3 s after a close
#: (the "Connection failed" alert), one subscription per advertised channel; events to the console.
_PLAYER_PAGE = """<!doctype html><script>
const url = new URLSearchParams(location.search).get("url");
const say = (s) => console.log("PLAYER " + s);
let attempt = 0, subs = 0;
function open() {
  attempt++;
  say("attempt " + attempt);
  const w = new Worker("worker.js");
  const giveUp = setTimeout(() => w.postMessage({ type: "close" }), 10000);
  w.onmessage = (ev) => {
    const m = ev.data;
    if (m.type === "open") { clearTimeout(giveUp); say("open " + m.protocol); }
    else if (m.type === "close") { clearTimeout(giveUp); say("alert ws:connection-failed " + m.code); w.terminate(); setTimeout(open, 3000); }
    else if (m.type === "message" && typeof m.data === "string") {
      const msg = JSON.parse(m.data);
      say("op " + msg.op);
      if (msg.op === "advertise") for (const ch of msg.channels)
        w.postMessage({ type: "data", data: JSON.stringify({ op: "subscribe", subscriptions: [{ id: subs++, channelId: ch.id }] }) });
    } else if (m.type === "message" && new Uint8Array(m.data)[0] === 1) { say("data"); }
  };
  w.postMessage({ type: "open", data: { wsUrl: url, protocols: ["foxglove.websocket.v1", "foxglove.sdk.v1"] } });
}
open();
</script>"""


@pytest.mark.slow
def test_lichtblicks_player_in_chromium_opens_on_its_first_attempt(fmu_dir, tmp_path):
    """The player's worker and retry logic in headless Chromium, the page served from loopback.

    Chromium is optional (Debian's ``chromium``; .ci/run does not install it): without it the
    test skips, and the test above covers the same handshake and sequence without a browser.
    """
    import http.server
    import os
    import shutil
    import signal

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (optional: apt-get install chromium)")
    page = tmp_path / "page"
    page.mkdir()
    (page / "index.html").write_text(_PLAYER_PAGE)
    (page / "worker.js").write_text(_PLAYER_WORKER)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(page), **k)

        def log_message(self, *a):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    served = _live_run(fmu_dir, tmp_path, stop_time=2.0)
    browser = None
    events: list[str] = []
    try:
        port = served.port(timeout=60)
        url = f"http://localhost:{httpd.server_address[1]}/index.html?url=ws://127.0.0.1:{port}"
        argv = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0"]
        argv += [f"--user-data-dir={tmp_path / 'profile'}", url]
        browser = subprocess.Popen(
            argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        deadline = time.monotonic() + 60
        for line in browser.stderr:
            m = re.search(r'"PLAYER ([^"]*)"', line)
            if m:
                events.append(m.group(1))
                if m.group(1) == "data" or m.group(1).startswith("alert") or time.monotonic() > deadline:
                    break
            elif time.monotonic() > deadline:
                break
    finally:
        if browser is not None and browser.poll() is None:
            os.killpg(browser.pid, signal.SIGKILL)
            browser.wait(timeout=10)
        httpd.shutdown()
        served.kill()
    assert events[:3] == ["attempt 1", "open foxglove.sdk.v1", "op serverInfo"], events
    assert "op advertise" in events and events[-1] == "data", events  # no alert, no second attempt


@pytest.mark.parametrize(
    "host, said",
    [
        ("nosuchhost.invalid", "'nosuchhost.invalid' is no host name or address"),
        ("192.0.2.1", "192.0.2.1 is no address of this machine"),  # a documentation address
    ],
)
def test_a_host_that_cannot_be_served_is_named_not_the_port(host, said):
    """A bad --host is told what is wrong with the host; only a port in use is told to change it."""
    pytest.importorskip("foxglove")
    from cosim.live.server import LiveError, LiveSink

    with pytest.raises(LiveError) as e:
        LiveSink(host=host, port=0)
    assert said in str(e.value) and "another port" not in str(e.value)
    first = LiveSink(port=0)
    try:
        with pytest.raises(LiveError, match="choose another port"):
            LiveSink(port=first.port)
    finally:
        first.close()
