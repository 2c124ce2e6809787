"""The paper run's MCAP log read back with the mcap reader, and the summary."""

from __future__ import annotations

import json
from collections import defaultdict

import pytest
from mcap.reader import make_reader

from .helpers import require

pytestmark = pytest.mark.slow

EXACT = {
    "k1": 0.70710678,
    "k2": 1.38355107,
    "t_ss": 7.22777801,
    "zeta": 0.82266439,
    "k2_att": 6.91775535,
    "k1_att": 1.85980582,
}
STEPS_NS = {"trajectory": 10_000_000, "posture": 10_000_000, "attitude": 2_000_000, "plant": 1_000_000}


def _strict_json(data: bytes):
    def no_constants(name):
        raise ValueError(f"non-JSON constant {name}")

    return json.loads(data, parse_constant=no_constants)


@pytest.fixture(scope="module")
def log_contents(paper_run):
    _, log, _ = paper_run
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        times = defaultdict(list)
        samples = defaultdict(list)
        schemas = {}
        counts = defaultdict(int)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] += 1
            times[topic].append((message.log_time, message.publish_time))
            schemas[topic] = (schema.name, json.loads(schema.data))
            if counts[topic] % 97 == 1 or not topic.endswith(("outputs", "inputs")):
                samples[topic].append(message.data)
    return summary, times, samples, schemas, counts


def test_file_is_finished_with_summary_and_statistics(log_contents, paper_run):
    summary, _, _, _, counts = log_contents
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == sum(counts.values()) == paper_run[0]["log_messages"]
    assert summary.statistics.chunk_count >= 60  # a chunk per simulated second at least (bounded flush)
    for ci in summary.chunk_indexes:
        assert ci.compression == "zstd"


def test_every_signal_channel_has_one_message_per_communication_point(log_contents, paper_run):
    _, times, _, _, counts = log_contents
    steps = {name: round(60e9 / h) for name, h in STEPS_NS.items()}
    for name, n in steps.items():
        assert counts[f"/{name}/outputs"] == n + 1, name
        if name != "trajectory":  # the trajectory has no inputs
            assert counts[f"/{name}/inputs"] == n + 1, name
    assert "/trajectory/inputs" not in counts
    # and the master's own step count agrees
    ex = paper_run[0]
    assert ex["step_sizes"] == {k: v / 1e9 for k, v in STEPS_NS.items()}


def test_log_time_is_simulation_time(log_contents):
    _, times, _, _, _ = log_contents
    for name, h in STEPS_NS.items():
        for kind in ("outputs", "inputs"):
            topic = f"/{name}/{kind}"
            if topic not in times:
                continue
            stamps = times[topic]
            assert [lt for lt, _ in stamps] == [k * h for k in range(len(stamps))], topic
            assert all(lt == pt for lt, pt in stamps)
    for topic in ("/tf", "/scene", "/path/flown", "/log"):
        lts = [lt for lt, _ in times[topic]]
        assert lts == sorted(lts) and lts[0] >= 0 and lts[-1] <= 60 * 10**9, topic
    assert len(times["/tf"]) == 60 * 50 + 1  # 50 Hz scene, start and stop included


def test_every_message_parses_and_matches_its_schema(log_contents):
    jsonschema = require("jsonschema")
    _, _, samples, schemas, _ = log_contents
    for topic, messages in samples.items():
        name, schema = schemas[topic]
        if topic.startswith("/") and topic.endswith(("outputs", "inputs")):
            assert schema["type"] == "object"
            assert all(p["type"] == "number" for p in schema["properties"].values())
        else:
            assert name.startswith("foxglove.")
        validator = jsonschema.Draft7Validator(schema)
        for data in messages:
            msg = _strict_json(data)
            validator.validate(msg)
            if topic.endswith(("outputs", "inputs")):
                assert set(msg) == set(schema["properties"])


def test_log_channel_records_start_and_finish(log_contents):
    _, _, samples, _, _ = log_contents
    texts = [_strict_json(d)["message"] for d in samples["/log"]]
    assert any("run started" in t for t in texts)
    assert any("run finished" in t for t in texts)


def test_summary_gains_are_exact(paper_run):
    summary = paper_run[0]
    g = summary["gains"]
    for a in "xyz":
        assert abs(g[f"k1_{a}"] - EXACT["k1"]) < 1e-6
        assert abs(g[f"k2_{a}"] - EXACT["k2"]) < 1e-6
    assert abs(g["t_ss_x"] - EXACT["t_ss"]) < 1e-6 and abs(g["zeta_x"] - EXACT["zeta"]) < 1e-6
    for a in ("phi", "theta", "psi"):
        assert abs(g[f"k2_{a}"] - EXACT["k2_att"]) < 1e-6
        assert abs(g[f"k1_{a}"] - EXACT["k1_att"]) < 1e-6


def test_summary_metrics_of_the_paper_run(paper_run):
    m = paper_run[0]["metrics"]
    # python -m tests.measure ("gauss-seidel"): 3.29e-4 m, 8.98e-3 m, tilt 0.03256, phi 0.02522, theta 0.02227
    assert m["final_position_error_m"] < 4.3e-4
    assert 7e-3 < m["position_error_at_20s_m"] < 1.2e-2
    assert m["max_tilt_rad"] < 0.0424 and m["max_abs_phi_rad"] < 0.0328 and m["max_abs_theta_rad"] < 0.029
    assert m["saturated_steps"] == 0
    # energy: README 6542 J, 109 W; the continuous loop's 6542.0097 J differs by 1.03e-3 J
    # (tests/test_reference.py bounds the difference); here the README's rounded numbers
    assert round(m["energy_J"]) == 6542
    assert round(m["mean_power_W"]) == 109
    assert paper_run[0]["stop_time"] == 60.0


def test_log_read_back_by_the_project_reader(paper_run):
    from cosim.log.reader import read_topics, summary_info

    _, log, collector = paper_run
    info = summary_info(log)
    assert info["complete"]
    series = read_topics(log, ["/plant/outputs"])["/plant/outputs"]
    t, x = collector.series("plant", "x")
    assert len(series.t) == len(t)
    assert (series["x"] == x).all()  # repr round-trip: the log holds the exact doubles
