"""Our PDM-Closed against the official planner: rerun it on the inputs of the official v2 reference caches.

Every official metric cache (``shared/navsim_reference/v2``) holds the trajectory the official
``PDMClosedPlanner`` produced at caching time, the objects it saw (``current_tracked_objects``), the ego state,
the centerline and the red lights on the route - everything :func:`navsim_ext.pdm.caching.run_pdm_closed` needs
except the speed limit of the ego's lane, which lives in the map and is not recorded. So the limit is searched:
a 0.25 m/s grid over 1-35 m/s, a 20x finer grid around its best value, then a bounded scalar search, stopping
once the plan matches.
One scalar cannot fit 51 poses to 1e-9 m by accident: a scene matched that closely is reproduced exactly, proposal
choice included. Scenes where the ego stands (every limit gives the same plan) are reported as such.

    python bench/pdm_closed_crosscheck.py [--reference DIR] [--scenes N | --tokens T1,T2 --result-name NAME]

Prints a line per scene and writes ``bench/results/pdm_closed_crosscheck.json`` (per scene: limit found,
largest position / heading error over the 51 states, chosen proposal, whether the limit mattered).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
EXACT_M = 1e-8  # a scene whose plan is this close everywhere counts as reproduced


def scene_inputs(cache, raw, source: str):
    """What :func:`run_pdm_closed` needs of one official cache, read once per scene: (fields, tracks at t0)."""
    from navsim_ext.pdm.official_convert import current_tracks

    return {f.name: getattr(cache, f.name) for f in fields(cache) if f.init}, current_tracks(raw, source)


def plan_errors(inputs, tracks, official: np.ndarray, limit: float):
    """(largest position error [m], largest heading error [rad], chosen proposal) of our plan vs the official."""
    from navsim_ext.common.se2 import normalize_angle
    from navsim_ext.pdm.caching import run_pdm_closed

    result = run_pdm_closed(inputs, tracks, limit)
    ours = result["trajectory"][:, :3]
    heading = np.abs(normalize_angle(ours[:, 2] - official[:, 2]))
    return float(np.abs(ours[:, :2] - official[:, :2]).max()), float(heading.max()), int(result["best"])


def search_limit(cache, raw, source: str):
    """Best speed limit: a 0.25 m/s grid, a 0.0125 m/s grid around its best value, then a bounded scalar search
    (the error is V-shaped around the true limit) and the roundings of its result to 2-6 decimals; returns
    (limit, errors at it, whether the limit matters)."""
    from scipy.optimize import minimize_scalar

    inputs, tracks = scene_inputs(cache, raw, source)
    planned: dict = {}  # limit -> plan_errors: the grids, the search and the roundings revisit values

    def errors(limit: float):
        if limit not in planned:
            planned[limit] = plan_errors(inputs, tracks, cache.reference_poses, limit)
        return planned[limit]

    def error(limit: float) -> float:
        return errors(float(limit))[0]

    coarse = np.arange(1.0, 35.0, 0.25)
    coarse_errors = [error(limit) for limit in coarse]
    depends = float(np.ptp(coarse_errors)) > EXACT_M
    best = float(coarse[int(np.argmin(coarse_errors))])
    if depends and min(coarse_errors) > EXACT_M:
        fine = best + np.arange(-20, 21) * 0.0125
        best = float(fine[int(np.argmin([error(limit) for limit in fine]))])
        if error(best) > EXACT_M:
            found = minimize_scalar(error, bounds=(best - 0.0125, best + 0.0125), method="bounded",
                                    options={"xatol": 1e-9})
            # maps give limits to a few decimals; the search lands within xatol of one, not on it
            candidates = [best, float(found.x)] + [round(float(found.x), k) for k in range(2, 7)]
            best = min(candidates, key=error)
    return best, errors(best), depends


def main(argv=None) -> int:
    from navsim_ext.pdm.cache import load_metric_cache
    from navsim_ext.pdm.official_reader import load_official_metric_cache

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference", default=str(REPO.parent / "shared" / "navsim_reference" / "v2"))
    parser.add_argument("--scenes", type=int, default=0, help="only the first N scenes (0 = all)")
    parser.add_argument("--tokens", default="", help="comma-separated scene tokens (default: every scene)")
    parser.add_argument("--result-name", default="pdm_closed_crosscheck")
    args = parser.parse_args(argv)
    reference = Path(args.reference)
    expected_path = reference / "expected.json"
    if not expected_path.is_file():
        raise FileNotFoundError(f"{expected_path} not found: pass --reference <navsim_reference/v2>")
    expected = json.loads(expected_path.read_text())["scenes"]
    wanted = [t.strip() for t in args.tokens.split(",") if t.strip()]
    unknown = [t for t in wanted if t not in expected]
    if unknown:
        raise ValueError(f"--tokens {unknown}: not scenes of {expected_path}")
    tokens = (wanted or sorted(expected))[: args.scenes or None]
    started, rows = time.perf_counter(), []
    for i, token in enumerate(tokens, 1):
        source = str(reference / expected[token]["cache_file"])
        cache, raw = load_metric_cache(source), load_official_metric_cache(source)
        limit, (position, heading, chosen), depends = search_limit(cache, raw, source)
        rows.append({"token": token, "layout": expected[token]["layout"], "speed_limit_found": round(limit, 6),
                     "limit_matters": depends, "max_position_error_m": position, "max_heading_error_rad": heading,
                     "chosen_proposal": chosen, "reproduced": position <= EXACT_M})
        print(f"[{i:>2}/{len(tokens)}] {token} {expected[token]['layout']:<12} limit "
              f"{limit:8.4f}{'' if depends else ' (any)'}  position error {position:.1e} m  heading error "
              f"{heading:.1e} rad  proposal {chosen}", flush=True)
    reproduced = sum(r["reproduced"] for r in rows)
    result = {
        "benchmark": "pdm_closed_crosscheck", "reference": str(reference), "scenes": len(rows),
        "reproduced": reproduced, "exact_threshold_m": EXACT_M,
        "limit_insensitive_scenes": sum(not r["limit_matters"] for r in rows),
        "max_position_error_m": max(r["max_position_error_m"] for r in rows),
        "max_heading_error_rad": max(r["max_heading_error_rad"] for r in rows),
        "seconds": round(time.perf_counter() - started, 1),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "rows": rows,
    }
    print(f"reproduced {reproduced} of {len(rows)} official PDM-Closed plans to {EXACT_M:g} m "
          f"({result['limit_insensitive_scenes']} do not depend on the limit); largest errors "
          f"{result['max_position_error_m']:.1e} m, {result['max_heading_error_rad']:.1e} rad")
    out = REPO / "bench" / "results" / f"{args.result_name}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
