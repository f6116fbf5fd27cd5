"""repose bench theta: the agreement and cost figures over piles (no tilts run here)."""

from __future__ import annotations

import math

from bench import theta as bt


def _pile(shape: str, seed: int, ref: float, aqs: float, ref_cpu: float, aqs_cpu: float) -> dict:
    d = bt.difference(ref, aqs)
    return {"shape": shape, "preparation": "drop", "seed": seed, "difference_deg": d,
            "cost_ratio": ref_cpu / aqs_cpu,
            "reference": {"theta_s": ref, "cpu_s": ref_cpu},
            "aqs": {"theta_s": aqs, "cpu_s": aqs_cpu}}


def test_agreement_is_within_the_reference_increment_and_a_miss_disagrees():
    piles = [
        _pile("dimer", 0, 20.0, 19.55, 10.0, 1.0),  # 0.45 below: agrees
        _pile("dimer", 1, 20.0, 20.5, 10.0, 2.0),  # exactly one increment above: agrees
        _pile("dimer", 2, 20.0, 20.6, 30.0, 1.0),  # beyond the increment: disagrees
        _pile("dimer", 3, 20.0, math.nan, 10.0, 1.0),  # aqs found nothing: disagrees
        _pile("dimer", 4, math.nan, math.nan, 10.0, 1.0),  # neither found one: agrees
    ]
    s = bt.summarise(piles)
    assert s["piles"] == 5
    assert s["agreement_fraction"] == 0.6
    assert math.isclose(s["max_disagreement_deg"], 0.6)
    assert len(s["disagreements"]) == 2 and "seed 2" in s["disagreements"][0]
    # median of the per-pile ratios (10, 5, 30, 10, 10), not the ratio of the totals (70/6)
    assert s["cost_ratio"] == 10.0 and math.isclose(s["cost_ratio_total"], 70 / 6)
    g = s["per_group"]["dimer/drop"]
    assert g["piles"] == 5 and g["agree"] == 3
    assert math.isclose(g["theta_s_reference_mean"], 20.0)  # the NaN pile left out


class _Payload:
    """A pickle that runs a shell command when it is loaded (what was planted, issue 24)."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_a_planted_pickle_in_the_cache_is_never_run(tmp_path):
    import pickle

    import numpy as np

    marker = tmp_path / "ran"
    cache = tmp_path / "cache"
    (cache / "packings").mkdir(parents=True)
    evil = pickle.dumps(_Payload(marker))
    for suffix in (".pkl", ".nc"):  # the cache file's old name and its present one
        (cache / "packings" / f"monomer_lattice_40_0{suffix}").write_bytes(evil)
    pk, cpu = bt._packing(1, "lattice", 40, 0, cache)
    assert not marker.exists(), "the planted pickle ran"
    assert pk.state.pos.shape[0] > 40 and cpu > 0  # prepared again
    again, cpu_again = bt._packing(1, "lattice", 40, 0, cache)  # now from the cache (netCDF)
    assert not marker.exists()
    assert np.array_equal(again.state.pos, pk.state.pos) and cpu_again == cpu
    assert (cache / "packings" / "monomer_lattice_40_0.nc").read_bytes()[:4] == b"\x89HDF"
