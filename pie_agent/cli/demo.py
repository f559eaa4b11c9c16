"""End-to-end demo on the synthetic world: generate -> anchors -> caches -> train -> score -> submission -> PNGs.

    python -m pie_agent.cli.demo                      # defaults: ~6-10 min on 2 CPU cores, output in runs/demo
    python -m pie_agent.cli.demo --pie-steps 1000 --train-scenes 400 --out runs/demo_big
    python -m pie_agent.cli.demo --fresh              # start over instead of reusing runs/demo

Every step is resumable: a second run reuses the world, the caches and the checkpoints (a changed setting
redoes that step and the ones after it; ``--fresh`` redoes everything). The final table compares PIE with
the constant-velocity agent, the trained ego-status MLP and the human log replay (PDMS, EPDMS, sub-scores),
all scored by our PDM scorer on held-out test logs. A few CPU minutes of training on a small synthetic world
demonstrate the pipeline; the numbers are not the paper's result. See docs/demo.md.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

os.environ.setdefault("OMP_NUM_THREADS", "1")

HONEST_NOTE = ("NOTE: PIE was trained for {budget} on {scenes} synthetic scenes. This demonstrates "
               "the pipeline end to end; it is not the paper's result (which trains the full model on navtrain on GPUs).")
SUBMISSION_METADATA = {"team_name": "pie-navsim demo", "authors": "pie-navsim", "email": "demo@example.com",
                       "institution": "none", "country": "none"}
DEMO_OWNED = ("world", "runs", "steps", "pictures", "submission.pkl", "summary.json", "summary.md")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo", help="output folder (reused when it exists)")
    p.add_argument("--fresh", action="store_true", help="delete this demo's earlier outputs in --out and start over")
    p.add_argument("--train-scenes", type=int, default=240)
    p.add_argument("--test-scenes", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", default="256x144", help="camera WxH of the generated world")
    p.add_argument("--workers", type=int, default=2, help="processes for generation and PIE feature caching")
    p.add_argument("--pie-steps", type=int, default=240,
                   help="PIE optimiser steps (warm-up + cosine lr; same result on a busy machine); 0 = use --pie-minutes")
    p.add_argument("--pie-warmup-steps", type=int, default=20)
    p.add_argument("--pie-minutes", type=float, default=4.0,
                   help="PIE training wall-time budget (minutes, constant lr), used when --pie-steps is 0")
    p.add_argument("--pie-batch-size", type=int, default=8)
    p.add_argument("--pie-lr", type=float, default=1e-3,
                   help="AdamW lr; the paper uses 2e-4, the demo more because it only takes a few hundred steps")
    p.add_argument("--pie-precision", default="auto",
                   help="Lightning precision of PIE training (auto: bf16-mixed on a CPU with bf16 kernels)")
    p.add_argument("--ego-epochs", type=int, default=30)
    p.add_argument("--num-pictures", type=int, default=3, help="test scenes drawn as BEV + camera PNGs")
    return p


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_demo_outputs(cfg, runner, core: Dict[str, Any], out: Path, num_pictures: int) -> Dict[str, Any]:
    """Submission pickle (+ re-score of it) and the pictures, as two more resumable steps."""
    from pie_agent.pipeline import test_split
    from pie_agent.pipeline_outputs import (choose_picture_tokens, draw_pictures, rescore_submission,
                                            write_trajectories_submission)

    def submission(resume: bool) -> Dict[str, Any]:
        written = write_trajectories_submission(core["test"]["files"]["pie"], str(out / "submission.pkl"),
                                                SUBMISSION_METADATA)
        written["rescored_EPDMS"] = rescore_submission(written["path"], str(cfg.work / "metric_cache_v2"),
                                                       str(cfg.work / "score_submission_v2"), test_split(cfg))
        return written

    sub = runner.run("submission", {"metadata": SUBMISSION_METADATA}, ["test_trajectories", "metric_caches"],
                     [out / "submission.pkl", cfg.work / "score_submission_v2"], submission,
                     title="submission pickle (v2) of PIE + re-score")

    def pictures(resume: bool) -> Dict[str, Any]:
        tokens = choose_picture_tokens(core["test"]["test_tokens"], core["test"]["command_labels"], num_pictures)
        drawn = draw_pictures(cfg.root, core["training"]["pie"]["checkpoint"], core["anchors"]["path"], tokens,
                              out / "pictures") if tokens else []
        (out / "pictures").mkdir(parents=True, exist_ok=True)
        return {"pictures": drawn + [shutil.copyfile(core["anchors"]["picture"], out / "pictures" / "anchors.png")]}

    pics = runner.run("pictures", {"count": num_pictures}, ["test_trajectories"], [out / "pictures"], pictures,
                      title=f"pictures: BEV + camera of {num_pictures} test scenes")
    return {"submission": sub, "pictures": [str(p) for p in pics["pictures"]]}


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from pie_agent.pipeline import CORE_STEPS, PipelineConfig, config_dict, run_core
    from pie_agent.pipeline_outputs import list_files, markdown_table, summary_rows, text_table
    from pie_agent.pipeline_steps import StepRunner, finite_json, remove_paths

    out = Path(args.out).resolve()
    cfg = PipelineConfig(out=str(out), train_scenes=args.train_scenes, test_scenes=args.test_scenes, seed=args.seed,
                         image_size=args.image_size, workers=args.workers, pie_minutes=args.pie_minutes,
                         pie_steps=args.pie_steps, pie_warmup_steps=args.pie_warmup_steps,
                         pie_batch_size=args.pie_batch_size, pie_lr=args.pie_lr, ego_epochs=args.ego_epochs,
                         pie_precision=args.pie_precision)
    if args.num_pictures < 0:
        raise ValueError(f"--num-pictures must be >= 0, got {args.num_pictures}")
    budget = f"{args.pie_steps} steps" if args.pie_steps > 0 else f"{args.pie_minutes:g} CPU minute(s)"
    note = HONEST_NOTE.format(budget=budget, scenes=args.train_scenes)
    _log(f"pie-navsim demo -> {out}\n{note}")
    if args.fresh and out.exists():
        removed = remove_paths([out / name for name in DEMO_OWNED], out)
        _log(f"--fresh: removed {len(removed)} earlier output(s)")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    runner = StepRunner(out, total_steps=CORE_STEPS + 2, log=_log)
    core = run_core(cfg, runner)
    extras = run_demo_outputs(cfg, runner, core, out, args.num_pictures)

    rows = summary_rows(core["scores"])
    table = text_table(rows)
    accuracy = core["test"]["action_head"]["accuracy"]
    rescored = extras["submission"]["rescored_EPDMS"]["score"]
    lines = [f"Held-out test split: {core['test']['tokens']} scenes; scores in percent (our PDM scorer; sub-scores "
             "from the EPDMS run, C from the PDMS run; EC needs consecutive scenes of a log: '-' here).",
             table,
             f"A-Head accuracy on the test commands: {'-' if accuracy is None else f'{100 * accuracy:.1f}%'}",
             f"Submission re-scored from the pickle: EPDMS {100 * float(rescored):.1f}", note]
    summary = {"note": note, "config": config_dict(cfg), "table": rows, "world": core["world"],
               "anchor_counts": core["anchors"]["counts"], "training": core["training"],
               "test": {k: v for k, v in core["test"].items() if k not in ("files", "test_tokens", "command_labels")},
               "scores": core["scores"], "submission": extras["submission"], "pictures": extras["pictures"],
               "steps": runner.timings, "total_s": round(time.perf_counter() - started, 1)}
    (out / "summary.json").write_text(json.dumps(finite_json(summary), indent=2) + "\n")
    (out / "summary.md").write_text("# pie-navsim demo\n\n" + markdown_table(rows) + "\n\n" + "\n\n".join(
        [lines[0], lines[2], lines[3], note]) + "\n")
    print("\n" + runner.timing_table() + "\n")
    print("\n".join(lines))
    print(f"\nOutputs in {out}:")
    for name, size in list_files(out, skip=("world", "runs", "steps")):
        print(f"  {name}  ({size / 1024:.0f} KiB)")
    print("  world/ (OpenScene logs, sensors, maps, splits), runs/ (anchors, caches, checkpoints, scores), steps/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
