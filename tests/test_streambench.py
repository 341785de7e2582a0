"""`socnav bench stream` end to end on a short case: the contract's keys and sane values."""

from __future__ import annotations

from server.live.streambench import machine_lag_ms_p99, run_stream_bench

KEYS = {
    "sessions",
    "fps_min",
    "frame_age_ms_p99",
    "input_latency_ms_p50",
    "input_latency_ms_p99",
    "tick_lag_ms_p99",
    "machine_lag_ms_p99",
    "cpu_percent",
}


def test_the_machine_floor_is_a_lag_in_ms():
    lag = machine_lag_ms_p99(seconds=0.5)
    assert lag is not None and 0.0 <= lag < 1000.0


def test_one_short_case_reports_every_key_with_frames_delivered():
    out = run_stream_bench([1], seconds=3.0, shards=1)
    (case,) = out["cases"]
    assert case.keys() >= KEYS
    assert case["sessions"] == 1
    assert case["fps_min"] > 5  # a functional check; rates are the benchmark's business
    assert case["input_latency_ms_p50"] is not None and case["input_latency_ms_p50"] > 0
    assert 0 < case["cpu_percent"] < 100 * (out["cores"] or 1)
