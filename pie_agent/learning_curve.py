"""Learning curve of one PIE training run: the scores of its epoch checkpoints against the optimiser step.

Answers "would a longer budget help?" without a second training: the run keeps every epoch's checkpoint
(``bench/learning.py --pie-keep-checkpoints``: ``checkpoint.save_top_k=-1``, ~145 MB each for the small preset),
every ``every``-th one is scored like the final weights, and the points are joined with the validation losses
the CSV logger wrote at those epochs. Pure helpers here; the bench runs the scoring.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

EPOCH_FILE = re.compile(r"^epoch=(\d+)\.ckpt$")
VAL_LOSSES = ("val/loss_epoch", "val/trajectory_loss_epoch")  # the columns a curve point reports


def epoch_checkpoints(checkpoint_dir: "str | Path") -> List[Dict[str, Any]]:
    """``epoch=NNN.ckpt`` files of a run's checkpoint folder, by epoch: ``[{epoch, step, path}]``.

    ``step`` is the checkpoint's own ``global_step`` (read through a memory map, not the weights), so a resumed
    or step-budgeted run reports the true optimiser step. A file without ``global_step`` is an error naming it.
    """
    import torch

    folder = Path(checkpoint_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"checkpoint folder {folder} does not exist")
    found = []
    for path in sorted(folder.iterdir()):
        match = EPOCH_FILE.match(path.name)
        if not match:
            continue
        try:  # our own training's files; the memory map (torch >= 2.1) spares reading the weights
            state = torch.load(path, map_location="cpu", mmap=True, weights_only=False)
        except TypeError:  # torch < 2.1 (NAVSIM pins 2.0.1) has no mmap argument
            state = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(state, Mapping) or "global_step" not in state:
            raise ValueError(f"{path}: not a Lightning checkpoint (no global_step)")
        found.append({"epoch": int(match.group(1)), "step": int(state["global_step"]), "path": str(path)})
    return sorted(found, key=lambda item: item["epoch"])


def select_points(checkpoints: Sequence[Mapping[str, Any]], every: int, final_step: int) -> List[Mapping[str, Any]]:
    """Every ``every``-th epoch checkpoint (epochs ``every - 1``, ``2 every - 1``, ...) strictly before the final
    step (the final weights are scored anyway)."""
    if every < 1:
        raise ValueError(f"learning curve: every must be >= 1, got {every}")
    return [c for c in checkpoints if (c["epoch"] + 1) % every == 0 and c["step"] < final_step]


def val_losses_by_epoch(rows: Sequence[Mapping[str, str]]) -> Dict[int, Dict[str, float]]:
    """``{epoch: {column: value}}`` of the CSV logger's rows (``pipeline_train.metrics_rows``) for ``VAL_LOSSES``."""
    out: Dict[int, Dict[str, float]] = {}
    for row in rows:
        values = {k: float(row[k]) for k in VAL_LOSSES if row.get(k)}
        if values and row.get("epoch"):
            out.setdefault(int(row["epoch"]), {}).update(values)
    return out


def curve_points(points: Sequence[Mapping[str, Any]], scores: Mapping[str, Mapping[str, Any]],
                 row_names: Mapping[str, Sequence[str]], val_losses: Mapping[int, Mapping[str, float]],
                 final: Mapping[str, Any]) -> List[Dict[str, Any]]:
    """One entry per scored checkpoint and the final weights, by step.

    ``points``: selected checkpoints (``{epoch, step}``); ``row_names[str(step)]``: ``{inference: score row}``
    names for that checkpoint (e.g. ``{"t8": "pie_step714", "t0": "pie_step714_t0"}``); ``final``: ``{epoch, step,
    rows}`` of the final weights. Each entry: step, epoch, EPDMS and PDMS (fractions) per inference row, and the
    validation losses logged at the end of that epoch (absent for a final step inside an epoch).
    """
    entries = []
    for point in [*points, final]:
        rows = final["rows"] if point is final else row_names[str(point["step"])]
        entries.append({
            "step": int(point["step"]), "epoch": int(point["epoch"]),
            "scores": {label: {"EPDMS": scores[name]["EPDMS"]["score"], "PDMS": scores[name]["PDMS"]["score"],
                               "row": name} for label, name in rows.items()},
            "val_losses": dict(val_losses.get(int(point["epoch"]), {})) if point is not final else {},
        })
    return sorted(entries, key=lambda entry: entry["step"])


def add_differences_to_final(entries: Sequence[Dict[str, Any]], epdms: Mapping[str, Mapping[str, float]],
                             seed: int = 0) -> None:
    """Adds ``minus_final`` to every earlier point's rows: its EPDMS minus the final weights' (same inference),
    per test scene, with the paired 95 % bootstrap interval in points
    (:func:`navsim_ext.evaluation.compare.paired_score_difference`). ``epdms``: ``{row: {token: score}}``."""
    from navsim_ext.evaluation.compare import paired_score_difference

    final = entries[-1]["scores"]
    for entry in entries[:-1]:
        for label, values in entry["scores"].items():
            if label in final:
                values["minus_final"] = paired_score_difference(epdms[values["row"]], epdms[final[label]["row"]],
                                                                seed=seed)


def curve_table(entries: Sequence[Mapping[str, Any]]) -> str:
    """One line per point: step, epoch, EPDMS (%) of each inference row with its difference to the final weights
    and interval where known, and the validation loss of that epoch."""
    lines = []
    for entry in entries:
        cells = []
        for label, values in sorted(entry["scores"].items()):
            gap = values.get("minus_final")
            cells.append(f"{label} {100 * values['EPDMS']:5.1f}"
                         + (f" ({gap['mean_difference']:+.1f} [{gap['low']:+.1f}, {gap['high']:+.1f}])" if gap else ""))
        val = entry["val_losses"].get("val/loss_epoch")
        lines.append(f"step {entry['step']:>6}  epoch {entry['epoch']:>3}  " + "   ".join(cells)
                     + (f"   val loss {val:.2f}" if val is not None else ""))
    return "\n".join(lines)


def plot_learning_curve(entries: Sequence[Mapping[str, Any]], baselines: Mapping[str, float], path: str,
                        title: Optional[str] = None) -> str:
    """EPDMS (points) of each inference row against the step, baselines as horizontal lines; writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    labels = sorted({label for entry in entries for label in entry["scores"]})
    steps = [entry["step"] for entry in entries]
    for label in labels:
        values = [100 * entry["scores"][label]["EPDMS"] if label in entry["scores"] else float("nan")
                  for entry in entries]
        ax.plot(steps, values, marker="o", label=f"PIE, 2-step DDIM from t = {label.lstrip('t')}")
    styles = iter(["--", ":", "-.", (0, (5, 1)), (0, (1, 3))])
    for name, value in baselines.items():
        ax.axhline(100 * value, color="grey", linestyle=next(styles, "--"), linewidth=1.0)
        ax.annotate(name, (steps[-1] if steps else 0, 100 * value), fontsize=8, color="dimgrey",
                    xytext=(4, 2), textcoords="offset points", ha="right")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("EPDMS on the test split [%]")
    ax.set_title(title or "PIE learning curve")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


__all__ = ["epoch_checkpoints", "select_points", "val_losses_by_epoch", "curve_points", "add_differences_to_final",
           "curve_table", "plot_learning_curve"]
