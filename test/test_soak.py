"""The soak benchmark (`s2l bench --only soak`), in its quick form: 600 scans of the office loop."""

import math

from s2l_slam.bench import run_benchmarks


def test_quick_soak_reports_flatness_and_memory():
    report = run_benchmarks(["soak"], quick=True, log=lambda *_: None)
    for metric in ("first_scan", "last_scan", "first_scan_cpu", "last_scan_cpu", "map_rebuild"):
        for q in ("p50", "p90", "p99"):
            assert report[f"soak.{metric}_ms.{q}"] > 0.0
    assert report["soak.scans"] == 600 and report["soak.window"] == 200
    assert 0 < report["soak.keyframes"] < 600 and report["soak.loop_closures"] >= 0
    ratio = report["soak.last_over_first_p50_cpu"]
    assert ratio > 0.0 and report["soak.flat_ok"] == float(ratio <= 2.0)
    assert report["soak.last_over_first_p50"] > 0.0
    assert not math.isnan(report["soak.keyframe_last_over_first_p50_cpu"])
    assert report["soak.rss_start_mb"] > 0.0 and report["soak.rss_end_mb"] > 0.0
    assert report["soak.memory_ok"] == float(report["soak.rss_growth_mb"] < 200.0)
    assert report["soak.wall_s"] > 0.0
