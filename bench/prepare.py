"""`repose bench prepare`: which integration scheme of the drop keeps the pile's structure.

Dropped piles at the paper's size (705 elements, Box(20, 36), stream feed, SPEC defaults) of
monomers, dimers and trimers x ``seeds`` seeds are prepared with each scheme of ``SCHEMES``:
the reference (the model's RunParams, Euler at dt = 0.01, today's default) and explicit
preparation schemes (``PrepareSettings.prep_integrator`` / ``prep_dt_fraction``: the step as a
fraction of the stability limit). Every pile is then analysed (``workflows.structure``: P_d,
p_d_bulk, psi6) and tilted by the SAME reference protocol (TiltSettings(mode='steps',
step=0.5), model Euler dt = 0.01), so Theta_s differs only through the packing.

Per scheme and shape: preparation CPU seconds and steps (medians), P_d, p_d_bulk, psi6 and
Theta_s (mean, sd), and against the reference: the difference of means, Welch's t-test and,
for Theta_s, the Mann-Whitney and Kolmogorov-Smirnov tests (scipy), per shape and for the
three shapes pooled (``pooled_theta``). Verdict (``PASS_RULE``): a scheme passes when no metric
of any shape differs detectably from the reference at a family-wise level of 5 % over that
scheme's comparisons (Bonferroni: every p >= 0.05 / m, m = shapes x (4 Welch tests + Theta_s
Mann-Whitney) + 2 pooled tests). The smallest difference each test would have
flagged (its resolution, ``t_crit x SE``) is reported beside it, so a pass is read against what
the seeds can resolve. Piles of one seed under different schemes start from the same random
numbers, but the drop is chaotic and later release points depend on the pile: the samples are
treated as independent.

Each finished pile is appended to a checkpoint file (JSON lines, ``--checkpoint``); a run that
is killed resumes there. One process, serial kernels.

Usage: ``repose bench prepare [--json] [--seeds N] [--schemes a,b] [--shapes 1,2,3]
[--checkpoint FILE] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the engine is imported where it runs: `repose --help` stays light
    from engine.preparation import PrepIntegrator

from .common import (
    cpu_timer,
    emit,
    jsonable,
    log_stderr,
    median,
    provenance,
    reference_detector,
)

N_ELEMENTS = 705  # the paper's pile [elements]
BOX = (20.0, 36.0)  # (width, height) [length]
SHAPES = (1, 2, 3)
DEFAULT_SEEDS = 10
REFERENCE = "model_euler_0.01"
# name -> (prep_integrator, prep_dt_fraction); 'model': the model's RunParams (Euler, dt 0.01)
SCHEMES: dict[str, tuple[PrepIntegrator, float]] = {
    REFERENCE: ("model", 0.45),
    "verlet_0.38": ("verlet", 0.38),  # dt 0.0199 at the defaults
    "euler_0.45": ("euler", 0.45),  # dt 0.0401
    "verlet_0.76": ("verlet", 0.76),  # dt 0.0398
    "euler_0.45_sleep": ("euler", 0.45),  # the same with sleeping grains (kernels section 10)
    "euler_0.45_sleep_gentle": ("euler", 0.45),  # sleeping, woken by a weight, held 10
}
# schemes whose drop puts grains at rest to sleep (PrepareSettings.prep_sleep), with the
# RunParams sleep thresholds they change from the defaults
SLEEPING: dict[str, dict[str, float]] = {
    "euler_0.45_sleep": {},
    "euler_0.45_sleep_gentle": {"wake_force": 1.0, "sleep_hold": 10.0},
}
TILTS = ("steps", "aqs")
DEFAULT_SCHEMES = (REFERENCE, "verlet_0.38", "euler_0.45")
METRICS = ("p_d", "p_d_bulk", "psi6", "theta_s")
FAMILY_ALPHA = 0.05
PASS_RULE = ("pass: for every shape, Welch t-test p >= 0.05/m on P_d, p_d_bulk, psi6 and "
             "Theta_s and Mann-Whitney p >= 0.05/m on Theta_s against the reference, and the "
             "same two tests on Theta_s of all shapes pooled (each pile minus its shape's "
             "reference mean); m = the scheme's number of tests (family-wise 5 %, Bonferroni)")


def pile_key(n: int, seed: int, scheme: str, tilt_mode: str = "steps",
             feed: str = "stream") -> str:
    return (f"{scheme}/n{n}/s{seed}" + (f"/{tilt_mode}" if tilt_mode != "steps" else "")
            + (f"/{feed}" if feed != "stream" else ""))


def run_pile(n: int, seed: int, scheme: str, tilt_mode: str = "steps",
             feed: str = "stream") -> dict[str, Any]:
    """Prepare one dropped pile with ``scheme``, analyse it and tilt it by the reference tilt
    ('steps': 0.5° dynamic steps, the 'fraction' detector) or by Table I's ('aqs': the default
    surface detector, stopping at Theta_s)."""
    from engine import (
        Box,
        ContactParams,
        PrepareSettings,
        RunParams,
        TiltSettings,
        linear_nmer,
        prepare,
        tilt,
    )
    from workflows.execution.tasks import structure_variables

    integrator, fraction = SCHEMES[scheme]
    contact = ContactParams()
    model = RunParams()
    prep_model = RunParams(**SLEEPING.get(scheme, {}))  # type: ignore[arg-type]
    settings = PrepareSettings(method="drop", n_elements=N_ELEMENTS, prep_integrator=integrator,
                               prep_dt_fraction=fraction, prep_sleep=scheme in SLEEPING,
                               feed=feed)  # type: ignore[arg-type]
    with cpu_timer() as t_prep:
        pk = prepare(Box(width=BOX[0], height=BOX[1]), linear_nmer(n, 2.0 * contact.radius),
                     contact, prep_model, settings, seed=seed)
    values, _meta = structure_variables(pk)
    with cpu_timer() as t_tilt:
        tilt_settings = (TiltSettings(mode="steps", step=0.5, detector=reference_detector())
                         if tilt_mode == "steps" else TiltSettings(mode="aqs"))
        res = tilt(pk, contact, model, tilt_settings)
    info = pk.info
    return {
        "key": pile_key(n, seed, scheme, tilt_mode, feed), "scheme": scheme, "tilt": tilt_mode,
        "feed": feed, "n": n, "seed": seed,
        "prep_integrator": integrator, "prep_dt_fraction": fraction, "prep_dt": info.dt,
        "settled": info.settled, "prep_steps": info.prep_steps,
        "prep_element_steps": info.prep_element_steps, "prep_time": info.prep_time,
        "settle_time": info.settle_time, "prep_cpu_s": t_prep["cpu"],
        "prep_wall_s": t_prep["wall"], "top_height": info.top_height,
        "p_d": values["p_d"], "p_d_bulk": values["p_d_bulk"], "psi6": values["psi6"],
        "theta_s": res.theta_s, "found": res.found, "tilt_steps": res.tilt_steps,
        "tilt_cpu_s": t_tilt["cpu"],
    }


def read_checkpoint(path: Path | None) -> dict[str, dict[str, Any]]:
    """Finished piles of an earlier (possibly killed) run, by key; a torn last line is ignored."""
    done: dict[str, dict[str, Any]] = {}
    if path is None or not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        done[row["key"]] = row
    return done


def _stats(x: list[float]) -> dict[str, float]:
    a = np.asarray([v for v in x if v is not None and math.isfinite(v)], dtype=np.float64)
    sd = float(a.std(ddof=1)) if a.size > 1 else math.nan
    return {"n": int(a.size), "mean": float(a.mean()) if a.size else math.nan, "sd": sd}


def compare(ref: list[float], other: list[float], m_tests: int) -> dict[str, Any]:
    """Difference of means, Welch's t-test and its resolution (smallest flagged |difference|).

    The resolution is t_crit x SE with SE = sqrt(sd_ref^2/n_ref + sd^2/n) and t_crit the
    two-sided Welch critical value at the Bonferroni level 0.05/m_tests.
    """
    from scipy import stats

    a = np.asarray([v for v in ref if v is not None and math.isfinite(v)], dtype=np.float64)
    b = np.asarray([v for v in other if v is not None and math.isfinite(v)], dtype=np.float64)
    out = {"delta_mean": math.nan, "se_diff": math.nan, "welch_p": math.nan,
           "resolution": math.nan}
    if a.size < 2 or b.size < 2:
        return out
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    out["delta_mean"] = float(b.mean() - a.mean())
    out["se_diff"] = se
    if se == 0.0:
        out["welch_p"] = 1.0 if out["delta_mean"] == 0.0 else 0.0
        out["resolution"] = 0.0
        return out
    dof = (va + vb) ** 2 / (va * va / (a.size - 1) + vb * vb / (b.size - 1))
    out["welch_p"] = float(stats.ttest_ind(b, a, equal_var=False).pvalue)
    out["resolution"] = float(stats.t.ppf(1.0 - FAMILY_ALPHA / m_tests / 2.0, dof) * se)
    return out


def pooled_theta(by: dict[tuple[str, int], list[dict[str, Any]]], scheme: str,
                 shapes: list[int], m_tests: int, reference: str = REFERENCE) -> dict[str, Any]:
    """Theta_s of every shape at once: each pile's Theta_s minus its shape's reference mean.

    A scheme that shifts every shape the same way is seen with ~sqrt(3) more piles than per
    shape; Welch and Mann-Whitney on the residuals (the shape means are removed, not the
    per-shape spreads). {} when a shape lacks two piles of either sample.
    """
    from scipy import stats

    a: list[float] = []
    b: list[float] = []
    for n in shapes:
        ref = [r["theta_s"] for r in by.get((reference, n), []) if math.isfinite(r["theta_s"])]
        oth = [r["theta_s"] for r in by.get((scheme, n), []) if math.isfinite(r["theta_s"])]
        if len(ref) < 2 or len(oth) < 2:
            return {}
        mu = float(np.mean(ref))
        a += [v - mu for v in ref]
        b += [v - mu for v in oth]
    out = compare(a, b, m_tests)
    out["mann_whitney_p"] = float(stats.mannwhitneyu(b, a, alternative="two-sided").pvalue)
    out["piles"] = [len(a), len(b)]
    level = FAMILY_ALPHA / m_tests
    out["fails"] = [name for name, p in (("welch", out["welch_p"]),
                                         ("mann_whitney", out["mann_whitney_p"]))
                    if not p >= level]
    return out


def summarise(rows: list[dict[str, Any]], schemes: list[str], shapes: list[int],
              reference: str = REFERENCE) -> dict:
    """Per scheme and shape: costs, metrics, tests against the reference, and the verdict."""
    from scipy import stats

    by: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["scheme"], r["n"]), []).append(r)
    m_tests = len(shapes) * (len(METRICS) + 1) + 2
    out: dict[str, Any] = {}
    for sch in schemes:
        per_shape: dict[str, Any] = {}
        ok_all = True
        complete = True
        undecided = False  # a test without two piles on either side
        for n in shapes:
            rs = by.get((sch, n), [])
            refs = by.get((reference, n), [])
            if not rs:
                complete = False
                continue
            entry: dict[str, Any] = {
                "piles": len(rs),
                "settled": int(sum(r["settled"] for r in rs)),
                "prep_dt": rs[0]["prep_dt"],
                "prep_cpu_s_median": median([r["prep_cpu_s"] for r in rs]),
                "prep_steps_median": median([r["prep_steps"] for r in rs]),
                "prep_element_steps_median": median([r["prep_element_steps"] for r in rs]),
                "tilt_cpu_s_median": median([r["tilt_cpu_s"] for r in rs]),
                "theta_s_found": int(sum(r["found"] for r in rs)),
            }
            for k in METRICS:
                entry[k] = _stats([r[k] for r in rs])
            if sch != reference and refs:
                ref_cpu = median([r["prep_cpu_s"] for r in refs])
                entry["prep_cpu_ratio_to_reference"] = entry["prep_cpu_s_median"] / ref_cpu
                tests: dict[str, Any] = {}
                for k in METRICS:
                    tests[k] = compare([r[k] for r in refs], [r[k] for r in rs], m_tests)
                a = [r["theta_s"] for r in refs if math.isfinite(r["theta_s"])]
                b = [r["theta_s"] for r in rs if math.isfinite(r["theta_s"])]
                if len(a) >= 2 and len(b) >= 2:
                    tests["theta_s"]["mann_whitney_p"] = float(
                        stats.mannwhitneyu(b, a, alternative="two-sided").pvalue)
                    tests["theta_s"]["ks_p"] = float(stats.ks_2samp(b, a).pvalue)
                level = FAMILY_ALPHA / m_tests
                ps = [tests[k]["welch_p"] for k in METRICS]
                ps.append(tests["theta_s"].get("mann_whitney_p", math.nan))
                undecided = undecided or not all(math.isfinite(p) for p in ps)
                fails = [k for k in METRICS if tests[k]["welch_p"] < level]
                if tests["theta_s"].get("mann_whitney_p", math.nan) < level:
                    fails.append("theta_s (Mann-Whitney)")
                entry["tests"] = tests
                entry["fails"] = fails
                ok_all = ok_all and not fails
                complete = complete and len(rs) == len(refs)
            per_shape[str(n)] = entry
        pooled: dict[str, Any] = {}
        if sch != reference:
            pooled = pooled_theta(by, sch, shapes, m_tests, reference)
            if pooled:
                ok_all = ok_all and not pooled["fails"]
            else:
                undecided = True
        verdict = "reference" if sch == reference else (
            "fail" if not ok_all else "undecided" if undecided else "pass")
        out[sch] = {"shapes": per_shape, "theta_s_pooled": pooled, "verdict": verdict,
                    "complete": complete, "bonferroni_level": FAMILY_ALPHA / m_tests}
    return out


def bench_prepare(seeds: int, schemes: list[str], shapes: list[int],
                  checkpoint: Path | None, reference: str = REFERENCE, tilt_mode: str = "steps",
                  feed: str = "stream") -> dict[str, Any]:
    """Run (or resume) every pile, seed by seed so a partial run stays balanced; summarise."""
    prov = provenance()
    done = read_checkpoint(checkpoint)
    rows: list[dict[str, Any]] = []
    warmed = False
    for seed in range(seeds):
        for n in shapes:
            for sch in schemes:
                key = pile_key(n, seed, sch, tilt_mode, feed)
                if key in done:
                    rows.append(done[key])
                    continue
                if not warmed:  # no pile's CPU time holds a compile
                    warm_up(schemes, tilt_mode)
                    warmed = True
                row = run_pile(n, seed, sch, tilt_mode, feed)
                log_stderr(f"{key}: prep {row['prep_cpu_s']:.1f} cpu-s {row['prep_steps']} steps "
                           f"dt {row['prep_dt']:.4g}, P_d {row['p_d']:.3f}, psi6 "
                           f"{row['psi6']:.3f}, theta_s {row['theta_s']:.1f}, tilt "
                           f"{row['tilt_cpu_s']:.1f} cpu-s")
                if checkpoint is not None:
                    with open(checkpoint, "a") as f:
                        f.write(json.dumps(jsonable(row)) + "\n")
                rows.append(row)
    try:
        import os
        load_end = [float(x) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        load_end = [math.nan] * 3
    return {
        "provenance": prov, "load_average_end": load_end,
        "scene": {"n_elements": N_ELEMENTS, "box": list(BOX), "method": "drop",
                  "feed": feed, "shapes": shapes, "seeds": seeds},
        "tilt": ("TiltSettings(mode='steps', step=0.5), RunParams() (Euler, dt 0.01) for all"
                 if tilt_mode == "steps" else
                 "TiltSettings(mode='aqs') (the surface detector, Table I's tilt) for all"),
        "schemes": {s: {"prep_integrator": SCHEMES[s][0],
                        "prep_dt_fraction": None if SCHEMES[s][0] == "model" else SCHEMES[s][1],
                        "prep_sleep": s in SLEEPING, "sleep_thresholds": SLEEPING.get(s)}
                    for s in schemes},
        "reference": reference, "pass_rule": PASS_RULE,
        "summary": summarise(rows, schemes, shapes, reference), "piles": rows,
    }


def warm_up(schemes: list[str], tilt_mode: str) -> None:
    """Compile the kernels of every scheme and of the tilt on a small drop."""
    from engine import Box, PrepareSettings, TiltSettings, linear_nmer, prepare, tilt

    for sch in schemes:
        integrator, fraction = SCHEMES[sch]
        pk = prepare(Box(width=8.0, height=14.0), linear_nmer(2, 0.8),
                     settings=PrepareSettings(n_elements=20, prep_integrator=integrator,
                                              prep_dt_fraction=fraction,
                                              prep_sleep=sch in SLEEPING), seed=0)
    tilt(pk, settings=TiltSettings(mode="aqs") if tilt_mode == "aqs" else
         TiltSettings(mode="steps", step=5.0, max_angle=10.0, detector=reference_detector()))


def _fmt(s: dict[str, float], digits: int = 3) -> str:
    return f"{s['mean']:.{digits}f} ± {s['sd']:.{digits}f}"


def format_report(res: dict[str, Any]) -> str:
    lines = [f"drop preparation schemes, {res['scene']['n_elements']} elements, "
             f"reference {res['reference']}; {res['pass_rule']}"]
    for sch, s in res["summary"].items():
        lines.append(f"{sch}: {s['verdict']}{'' if s['complete'] else ' (incomplete)'}")
        for n, e in s["shapes"].items():
            lines.append(
                f"  n={n} piles {e['piles']} dt {e['prep_dt']:.4g} prep "
                f"{e['prep_cpu_s_median']:.1f} cpu-s {e['prep_steps_median']:.0f} steps | P_d "
                f"{_fmt(e['p_d'])} bulk "
                f"{_fmt(e['p_d_bulk'])} psi6 {_fmt(e['psi6'])} theta_s {_fmt(e['theta_s'], 2)}")
            if "tests" in e:
                t = e["tests"]
                lines.append(
                    "    " + ", ".join(f"{k} d={t[k]['delta_mean']:+.3g} p={t[k]['welch_p']:.2g}"
                                       for k in METRICS)
                    + f", MW p={t['theta_s'].get('mann_whitney_p', math.nan):.2g}; cost "
                    f"{e['prep_cpu_ratio_to_reference']:.2f}x; fails {e['fails']}")
        if s.get("theta_s_pooled"):
            q = s["theta_s_pooled"]
            lines.append(f"  pooled theta_s d={q['delta_mean']:+.3g} p={q['welch_p']:.2g} "
                         f"MW p={q['mann_whitney_p']:.2g} resolution {q['resolution']:.3g}; "
                         f"fails {q['fails']}")
    return "\n".join(lines)



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench prepare`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help="seeds per scheme and shape")
    p.add_argument("--schemes", default=",".join(DEFAULT_SCHEMES),
                   help=f"comma-separated, from {', '.join(SCHEMES)}")
    p.add_argument("--shapes", default=",".join(map(str, SHAPES)), help="elements per grain")
    p.add_argument("--checkpoint", default=None, help="JSON-lines file of finished piles (resume)")
    p.add_argument("--reference", default=REFERENCE,
                   help=f"the scheme the others are tested against ({REFERENCE})")
    p.add_argument("--tilt", choices=TILTS, default="steps",
                   help="the tilt of every pile: steps (0.5 deg dynamic steps, the 'fraction' "
                        "detector) or aqs (Table I's: the surface detector)")
    p.add_argument("--feed", choices=("stream", "slow"), default="stream", help="drop feed")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench prepare``."""
    schemes = [s for s in args.schemes.split(",") if s]
    bad = [s for s in schemes if s not in SCHEMES]
    if bad or args.reference not in schemes:
        print(f"repose bench prepare: --schemes = {args.schemes!r}; allowed: a list of "
              f"{', '.join(SCHEMES)} that includes {args.reference} (--reference)",
              file=sys.stderr)
        return 2
    shapes = [int(x) for x in args.shapes.split(",") if x]
    ckpt = Path(args.checkpoint) if args.checkpoint else None
    res = jsonable(bench_prepare(args.seeds, schemes, shapes, ckpt, args.reference, args.tilt,
                                 args.feed))
    res["command"] = " ".join(
        ["repose bench prepare"] + (["--json"] if args.json else [])
        + [f"--seeds {args.seeds}", f"--schemes {args.schemes}", f"--shapes {args.shapes}"]
        + ([f"--checkpoint {args.checkpoint}"] if args.checkpoint else [])
        + [f"--reference {args.reference}", f"--tilt {args.tilt}", f"--feed {args.feed}"])
    return emit(res, args.out, args.json, format_report)
