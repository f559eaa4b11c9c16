"""Does PIE learn? Train the small preset on a synthetic world under a fixed CPU budget and score it against the
baselines with our PDM scorer (issue #8, "bench/learning.py").

A thin CLI over :mod:`pie_agent.pipeline` (the demo, ``python -m pie_agent.cli.demo``, runs the same steps):
generate a world (train + held-out test logs, split by log-name hash or ``--test-maps``) -> cluster the three
anchor sets on the training logs -> metric caches (v2 for EPDMS, v1 for PDMS) of the test logs -> feature
caches -> train the ego-status MLP and PIE (``--pie-steps`` optimiser steps with warm-up + cosine lr, or
``--pie-minutes`` of wall time at a constant lr; caching excluded; torch on every core) with
``navsim_ext.cli.run_training`` -> one pass over the test scenes writing every agent's trajectories (constant
velocity, ego MLP, PIE, human log replay) and the A-Head's predictions -> score each trajectories file with
EPDMS and PDMS -> :mod:`pie_agent.diagnostics` of each PIE checkpoint on training vs validation logs and per
site (trajectory fit; agent detection and BEV segmentation: the perception). PDM-Closed (privileged) is scored
as a reference row; each row's gap to the human is split by scene kind. Prints a table and writes
``bench/results/<--result-name>.json``. Rerunning with the same ``--out`` reuses finished steps (``--fresh``: not).

    python bench/learning.py --out /data/learning --train-scenes 2000 --test-scenes 300 --pie-steps 4000 \
        --pie-warmup-steps 150 --pie-lr 7e-4 --pie-gradient-clip 100 --inference-starts 0,4 --mlp-head-ablation
        # the committed run: 63 min of PIE training (bf16-mixed) on 2 cores, as much again for the MLP-head row
    python bench/learning.py --out /data/learning_ema ... --inference-starts 0 --pie-ema-decay 0.999 \
        --pie-config trajectory_cls_weight=30 --result-name learning_ema_cls30   # same flags otherwise
    python bench/learning.py --out /tmp/smoke --train-scenes 24 --test-scenes 6 --pie-minutes 1 \
        --ego-epochs 2 --image-size 128x72 --result-name learning_smoke   # pipeline check only
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

RESULTS = Path(__file__).resolve().parent / "results"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from code_version import code_version  # noqa: E402
from learning_report import curve_report, scene_reports, selection_differences, table, token_scores  # noqa: E402
from learning_rows import (fit_diagnosis, learning_curve, pdm_closed_row, pie_rows, train_mlp_head,  # noqa: E402
                           veto_rows)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="work folder (world, caches, runs); reused when it exists")
    p.add_argument("--fresh", action="store_true", help="redo every step instead of reusing --out")
    p.add_argument("--train-scenes", type=int, default=2000)
    p.add_argument("--test-scenes", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", default="320x180", help="camera WxH of the generated world")
    p.add_argument("--sensor-frames", default="history", choices=("history", "all"),
                   help="write sensors of history frames only (the agents read the current frame) or of all frames")
    p.add_argument("--test-maps", default="", help="hold out these map locations as the test split instead")
    p.add_argument("--test-pool", type=int, default=0, metavar="N",
                   help="draw the test scenes among the world's first N (e.g. 2300): a run with more --train-scenes "
                        "keeps the test split and training scenes of the smaller world of the same --seed")
    p.add_argument("--workers", type=int, default=2, help="processes for generation and caching")
    p.add_argument("--pie-preset", default="small")
    p.add_argument("--pie-minutes", type=float, default=60.0,
                   help="PIE training wall-time budget (constant lr); ignored when --pie-steps is given")
    p.add_argument("--pie-steps", type=int, default=0,
                   help="PIE training budget in optimiser steps (warm-up + cosine lr): the same result whatever "
                        "else runs on the machine; 0 = use --pie-minutes")
    p.add_argument("--pie-warmup-steps", type=int, default=100)
    p.add_argument("--pie-batch-size", type=int, default=8)
    p.add_argument("--pie-lr", type=float, default=2e-4)
    p.add_argument("--pie-precision", default="auto",
                   help="Lightning precision of PIE training: auto (bf16-mixed on a CPU with bf16 kernels, 16-mixed "
                        "on CUDA, else 32-true), 32-true, bf16-mixed, 16-mixed")
    p.add_argument("--pie-gradient-clip", type=float, default=0.0,
                   help="clip PIE's global gradient norm at this value (0 = off; PIE small's is ~100-400)")
    p.add_argument("--pie-ema-decay", type=float, default=None,
                   help="keep an EMA of PIE's weights (e.g. 0.999) from the end of warm-up: the PIE rows use it, "
                        "an extra row pie_raw scores the raw weights of the same run")
    p.add_argument("--pie-config", action="append", default=[], metavar="FIELD=VALUE",
                   help="PIEConfig override for PIE's training, repeatable (e.g. trajectory_cls_weight=30)")
    p.add_argument("--pie-seed", type=int, default=None,
                   help="seed of PIE's training only (--seed makes the world; PIE trains with seed 0 by default)")
    p.add_argument("--pie-keep-checkpoints", action="store_true",
                   help="keep every epoch checkpoint of PIE's training (~145 MB each) for --learning-curve-every")
    p.add_argument("--learning-curve-every", type=int, default=0, metavar="K",
                   help="also score every K-th epoch checkpoint the PIE run kept (paper inference and each "
                        "--inference-starts value): EPDMS against the optimiser step, JSON learning_curve + PNG")
    p.add_argument("--ego-epochs", type=int, default=50)
    p.add_argument("--inference-starts", default="",
                   help="comma-separated diffusion start timesteps (e.g. 0,4): extra PIE rows from the same checkpoint "
                        "with PIEConfig.inference_start_timestep changed (the paper starts at 8)")
    p.add_argument("--drivable-check", action="store_true",
                   help="also score the same checkpoint with PIEConfig.drivable_check (not in the paper: pick among "
                        "the candidates the BEV head keeps on the drivable area): rows pie_drivable, pie_t<k>_drivable")
    p.add_argument("--candidate-oracle", action="store_true",
                   help="score every one of PIE's K candidates per test scene (paper inference and each "
                        "--inference-starts value): EPDMS of a perfect selector vs the head's pick, and of a "
                        "re-ranker learned on scored candidates of --scorer-scenes training scenes")
    p.add_argument("--scorer-scenes", type=int, default=1000, help="training scenes of --candidate-oracle's re-ranker")
    p.add_argument("--candidate-starts", default="", metavar="K,...",
                   help="with --candidate-oracle: analyse only these inference starts (default: the paper's and each "
                        "--inference-starts value); each costs a full candidate pass and its scoring")
    p.add_argument("--scorer-world-scenes", type=int, default=0,
                   help="with --candidate-oracle: the re-ranker also learns from a second synthetic world of this "
                        "many scenes (seed + 1, same maps; PIE does not train on it), <out>/scorer_world")
    p.add_argument("--motion-lidar-frames-back", type=int, default=0, metavar="N",
                   help="with --candidate-oracle: the re-ranker also reads the LiDAR N frames (0.5 s each) back, "
                        "moved into the current frame (static / moving returns, pie_agent.lidar_motion); PIE's own "
                        "inputs and training are unchanged")
    p.add_argument("--collision-veto", action="store_true",
                   help="with --candidate-oracle and PIE's dense head: also score the re-ranked rows, the 3-seed "
                        "ensemble's and the head's pick with PIEConfig.collision_veto (not in the paper): rows "
                        "<row>_veto, and the ensemble without it")
    p.add_argument("--mlp-head-ablation", action="store_true",
                   help="also train and score PIE with the Transfuser MLP head instead of the diffusion head "
                        "(same preset, budget and cache)")
    p.add_argument("--result-name", default="learning")
    p.add_argument("--allow-rerun", action="store_true",
                   help="run even if bench/results/ already holds a result of this recipe, --pie-seed and precision "
                        "(a repeat of one reproduced every row; e.g. to check that on another machine)")
    return p.parse_args(argv)


def parse_starts(text: str, flag: str) -> List[int]:
    """'0,4' -> [0, 4]; ValueError naming the flag for anything but comma-separated integers."""
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected comma-separated integers (inference start timesteps)") from None


def argument_defaults() -> Dict[str, Any]:
    """Every argument's default (what a result written before an option existed ran with)."""
    return vars(parse_args(["--out", "unused"]))


def refuse_rerun(args: argparse.Namespace) -> None:
    """SystemExit naming the committed results of this recipe, --pie-seed and precision, if there are any (other than
    the file this run writes, so a resumed run reports again): a repeat costs the full budget and measures nothing."""
    from learning_recipe import earlier_runs
    from pie_agent.pipeline_train import training_precision

    found = earlier_runs(vars(args), argument_defaults(), RESULTS, training_precision(args.pie_precision),
                         skip=RESULTS / f"{args.result_name}.json")
    if found:
        seed = 0 if args.pie_seed is None else args.pie_seed
        raise SystemExit(f"{', '.join(found)}: already a result of this recipe with --pie-seed {seed}; a rerun "
                         "reproduces it (session 33's repeat of a seed matched every row). Pass another --pie-seed "
                         "for a new draw (bench/seed_spread.py averages them), or --allow-rerun to repeat it on "
                         "purpose")


def main(argv=None) -> int:
    args = parse_args(argv)
    version = code_version()  # at the start: the checkout may move on while a run takes its hour
    import torch

    from pie_agent.pipeline import CORE_STEPS, PipelineConfig, run_core
    from pie_agent.pipeline_selection import run_candidate_selection
    from pie_agent.pipeline_steps import StepRunner, finite_json, remove_paths
    from navsim_ext.training.weight_averaging import RAW_WEIGHTS_KEY
    from pie_agent.config import PIEConfig
    from pie_agent.pipeline_train import cpu_has_bf16_kernels, cpu_model

    cfg = PipelineConfig(out=args.out, train_scenes=args.train_scenes, test_scenes=args.test_scenes, seed=args.seed,
                         image_size=args.image_size, test_maps=args.test_maps, sensor_frames=args.sensor_frames,
                         test_pool=args.test_pool,
                         workers=args.workers, pie_preset=args.pie_preset, pie_minutes=args.pie_minutes,
                         pie_batch_size=args.pie_batch_size, pie_lr=args.pie_lr, ego_epochs=args.ego_epochs,
                         pie_steps=args.pie_steps, pie_warmup_steps=args.pie_warmup_steps,
                         pie_precision=args.pie_precision, pie_gradient_clip=args.pie_gradient_clip,
                         pie_ema_decay=args.pie_ema_decay, pie_config=tuple(args.pie_config),
                         pie_seed=args.pie_seed, pie_keep_checkpoints=args.pie_keep_checkpoints,
                         scorer_world_scenes=args.scorer_world_scenes,
                         motion_lidar_frames_back=args.motion_lidar_frames_back)
    out = Path(args.out).resolve()
    if args.fresh and out.exists():
        remove_paths([out / "world", out / "runs", out / "steps", out / "scorer_world"], out)
    started, load_start = time.perf_counter(), os.getloadavg()
    starts = parse_starts(args.inference_starts, "--inference-starts")
    candidate_starts = parse_starts(args.candidate_starts, "--candidate-starts") or \
        [PIEConfig().inference_start_timestep, *starts]
    ema = args.pie_ema_decay is not None
    curve_every = args.learning_curve_every
    if curve_every < 0:
        raise ValueError(f"--learning-curve-every must be >= 0, got {curve_every}")
    for flag in ("scorer_world_scenes", "motion_lidar_frames_back", "candidate_starts", "collision_veto"):
        if getattr(args, flag) and not args.candidate_oracle:
            raise ValueError(f"--{flag.replace('_', '-')} feeds --candidate-oracle's re-ranker: pass "
                             "--candidate-oracle too")
    if not args.allow_rerun:
        refuse_rerun(args)
    extra_steps = (1 + (1 if starts else 0) + ema + args.drivable_check + 2 * args.candidate_oracle + args.collision_veto
                   + (args.scorer_world_scenes > 0)
                   + 2 * args.mlp_head_ablation + (curve_every > 0)
                   + 1)  # PDM-Closed ... fit diagnosis
    runner = StepRunner(out, total_steps=CORE_STEPS + extra_steps)
    core = run_core(cfg, runner)
    reference = pdm_closed_row(cfg, core, runner)
    ablation: Dict[str, Any] = {}
    if ema:  # the same run's raw weights: what the average adds
        ablation.update(pie_rows(cfg, core, {"pie_raw": {"weights": RAW_WEIGHTS_KEY}}, runner, "raw_weight_rows"))
    if starts:
        ablation.update(pie_rows(cfg, core, {f"pie_t{k}": {"inference_start_timestep": k} for k in starts}, runner,
                                 "inference_ablation"))
    if args.drivable_check:  # the same weights and inference starts, candidates checked on the predicted BEV
        rows = {"pie": {}, **{f"pie_t{k}": {"inference_start_timestep": k} for k in starts}}
        checked = {f"{name}_drivable": {**v, "drivable_check": True} for name, v in rows.items()}
        ablation.update(pie_rows(cfg, core, checked, runner, "drivable_check_rows"))
    selection = run_candidate_selection(cfg, core, runner, candidate_starts, args.scorer_scenes) \
        if args.candidate_oracle else None
    if selection:
        selection_differences(cfg, selection)
        paper = f"t{PIEConfig().inference_start_timestep}"  # its row is "pie", the others "pie_t<k>"
        reranked = {f"pie{'' if label == paper else '_' + label}_reranked":
                    {"inference_start_timestep": int(label[1:]),
                     "candidate_scorer_path": report["learned_on_training_scenes"]["path"],
                     **cfg.reranker_agent_overrides()}
                    for label, report in selection.items()}
        # the same re-ranker, first among the candidates that pass history comfort (exact for the agent)
        reranked.update({f"{name}_hc_gate": {**row, "candidate_scorer_hc_gate": True} for name, row in reranked.items()})
        ablation.update(pie_rows(cfg, core, reranked, runner, "reranked_rows", upstream="candidate_selection"))
        if args.collision_veto:  # the same rankers, first among the candidates that miss PIE's own boxes
            ablation.update(pie_rows(cfg, core, veto_rows(reranked), runner, "collision_veto_rows",
                                     upstream="candidate_selection"))
    if args.mlp_head_ablation:
        mlp = train_mlp_head(cfg, core, runner)
        core["training"]["pie_mlp_head"] = mlp
        ablation.update(pie_rows(cfg, core, {"pie_mlp_head": {"diffusion_head": False, "checkpoint": mlp["checkpoint"]}},
                                 runner, "mlp_head_rows", upstream="train_pie_mlp_head"))
    curve = learning_curve(cfg, core, runner, curve_every, starts, {**core["scores"], **ablation}) \
        if curve_every else None
    fit = fit_diagnosis(cfg, core, runner)
    print(table({**core["scores"], **reference, **ablation}))
    scores = token_scores(cfg, [*core["scores"], *reference, *ablation])
    by_label, by_kind, by_cause, differences = scene_reports(cfg, scores)
    if curve:
        print(curve_report(cfg, curve, {**core["scores"], **reference},
                           {**scores, **token_scores(cfg, curve["scores"])}))
    for label, report in (selection or {}).items():
        print(f"candidate selection ({label}, EPDMS %): " + "  ".join(f"{k} {v}" for k, v in report.items()
                                                                       if not isinstance(v, dict)))
    print(f"A-Head accuracy on the test commands: {core['test']['action_head']['accuracy']}")
    for name, splits in fit.items():
        for split, values in splits.items():
            for label, part in (("trajectory fit", values), ("agent detection", values["agent_detection"]),
                                ("BEV IoU", {k: values["bev_segmentation"][k] for k in ("drivable_iou", "mean_iou")})):
                print(f"{label:<15} {name:<13} {split:<10} " + "  ".join(f"{k} {v}" for k, v in part.items()
                                                                         if not isinstance(v, dict)))
    print(runner.timing_table())
    result = {
        "benchmark": "learning", "machine": {"cpus": os.cpu_count(), "cpu_model": cpu_model(),
                                             "bf16_kernels": cpu_has_bf16_kernels(),
                                             "platform": platform.platform(),
                                             "torch": torch.__version__, "python": platform.python_version(),
                                             # of this invocation; training's own is under training.<row>
                                             "load_average_start_end": [round(load_start[0], 2),
                                                                        round(os.getloadavg()[0], 2)]},
        "code": version, "args": vars(args), "world": core["world"], "anchor_counts": core["anchors"]["counts"],
        "training": core["training"],
        "test": {k: v for k, v in core["test"].items() if k not in ("files", "test_tokens", "command_labels")},
        "scores": core["scores"], "reference_rows": reference, "ablations": ablation, "by_scene_label": by_label,
        "by_scene_kind": by_kind, "gap_to_human_by_cause": by_cause, "paired_differences": differences,
        "trajectory_fit": fit, "learning_curve": curve, "candidate_selection": selection, "steps": runner.timings,
        # a rerun that reuses finished steps reports each step's original seconds: the pipeline's real cost
        "pipeline_s": round(sum(t["seconds"] or t.get("original_seconds") or 0.0 for t in runner.timings.values()), 1),
        "this_invocation_s": round(time.perf_counter() - started, 1),
    }
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{args.result_name}.json"
    path.write_text(json.dumps(finite_json(result), indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
