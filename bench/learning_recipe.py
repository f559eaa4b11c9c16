"""What makes two ``bench/learning.py`` runs the same experiment: their recipe (every argument but where the run
writes and PIE's training seed) and the seed. Shared by ``bench/learning.py`` (which refuses to redo a committed
run by accident) and ``bench/seed_spread.py`` (which averages one recipe over seeds)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

# Where a run wrote, not what it measured: free to differ between the seeds of one recipe.
NOT_THE_RECIPE = ("out", "result_name", "fresh", "workers", "pie_seed", "allow_rerun")


def recipe_of(args: Mapping[str, Any], defaults: Mapping[str, Any]) -> Dict[str, Any]:
    """The arguments that define the recipe: every argument but :data:`NOT_THE_RECIPE`; one a result does not record
    (written before the option existed) as ``defaults`` says, which is what that run ran with."""
    keys = (set(args) | set(defaults)) - set(NOT_THE_RECIPE)
    return {key: args.get(key, defaults.get(key)) for key in sorted(keys)}


def seed_of(args: Mapping[str, Any]) -> int:
    """PIE's training seed of a run (``--pie-seed``; None is default_training.yaml's 0)."""
    return 0 if args.get("pie_seed") is None else int(args["pie_seed"])


def trained_precision(result: Mapping[str, Any]) -> Optional[str]:
    """The Lightning precision PIE trained in (``training.pie.precision``), None where the result predates it:
    ``--pie-precision auto`` resolves per machine, so the same arguments are another run on another CPU."""
    return ((result.get("training") or {}).get("pie") or {}).get("precision")


def recipe_differences(a: Mapping[str, Any], b: Mapping[str, Any], defaults: Mapping[str, Any]
                       ) -> Dict[str, Tuple[Any, Any]]:
    """What differs between the recipes of two learning results (``{"args", "training"}``): ``{name: (a's, b's)}``
    over the recipe's arguments and - where both record it - ``trained_precision``; empty: the same recipe."""
    recipe_a, recipe_b = recipe_of(a["args"], defaults), recipe_of(b["args"], defaults)
    differing = {key: (recipe_a[key], recipe_b[key]) for key in recipe_a if recipe_a[key] != recipe_b[key]}
    precision_a, precision_b = trained_precision(a), trained_precision(b)
    if None not in (precision_a, precision_b) and precision_a != precision_b:
        differing["trained_precision"] = (precision_a, precision_b)
    return differing


def earlier_runs(args: Mapping[str, Any], defaults: Mapping[str, Any], results: Path, precision: Optional[str],
                 skip: Optional[Path] = None) -> List[str]:
    """The ``learning*.json`` results under ``results`` (but ``skip``: the file this run will write) of the same
    recipe, seed and - where both are known - training precision as ``args``."""
    wanted, seed, found = {"args": args, "training": {"pie": {"precision": precision}}}, seed_of(args), []
    for path in sorted(Path(results).glob("learning*.json")):
        if skip is not None and path.resolve() == Path(skip).resolve():
            continue
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # not ours to judge here; bench/seed_spread.py names a broken file
        if result.get("benchmark") != "learning" or "args" not in result:
            continue
        if seed_of(result["args"]) == seed and not recipe_differences(wanted, result, defaults):
            found.append(str(path))
    return found
