"""repose bench failure: the failure outputs are timed beside the tilt (a tiny workload)."""

from __future__ import annotations

from bench import failure as bf


def test_measures_are_timed_per_pile_beside_their_tilt():
    res = bf.bench_failure(seeds=1, n_elements=60, reps=1)
    assert len(res["piles"]) == 6
    for p in res["piles"]:
        assert p["tilt_cpu_s"] > 0 and p["measures_cpu_s"] > 0
        assert p["fail_style"] in ("none", "surface", "block", "bulk")
    assert 0 < res["median_ratio"] <= res["largest_ratio"]
    assert "median ratio" in bf.format_report({**res, "command": "repose bench failure"})
