"""``cosim bench`` reports every key; its direct-call run computes what the co-simulation computes."""

from __future__ import annotations

import json

import pytest

from .test_cli import cosim

KEYS = (
    "real_time_factor",
    "real_time_factor_no_log",
    "fmi_overhead_ratio",
    "logging_overhead_ratio",
    "floor_ratio",
    "peak_rss_mb",
    "mcap_bytes_per_sim_s",
)


def test_bench_json_has_every_key(fmu_dir):
    r = cosim("bench", "--stop-time", "1", "--repeat", "1", "--json", fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in KEYS:
        assert isinstance(d[key], float) and d[key] > 0, key
    # runs 1-3 fly the same loop: the same final error (no durations are asserted)
    errs = d["final_position_error_m"]
    assert errs["logged"] == errs["no_log"]
    assert errs["direct"] == pytest.approx(errs["no_log"], rel=1e-9)


def test_bench_rejects_a_bad_stop_time():
    r = cosim("bench", "--stop-time", "-1")
    assert r.returncode == 2 and "--stop-time" in r.stderr
