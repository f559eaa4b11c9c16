"""The learning bench's extra rows and steps (bench/learning.py): PIE rows from one checkpoint with other
inference settings, the collision-veto rows, PDM-Closed, the learning curve, the MLP-head ablation and the fit
diagnosis. Each runs as one resumable :class:`pie_agent.pipeline_steps.StepRunner` step."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Dict

def pie_rows(cfg, core: Dict[str, Any], variants: Dict[str, Dict[str, Any]], runner, step: str,
             upstream: str = "train_pie") -> Dict[str, Any]:
    """Extra PIE rows: for each name, a PIEConfig override mapping (+ optional ``checkpoint``, and ``weights``:
    which entry of it, see :func:`variant_checkpoint`) -> test trajectories with ``compute_trajectory`` -> EPDMS
    and PDMS with the core run's caches."""
    from tqdm import tqdm

    from pie_agent.agent import PIEAgent
    from pie_agent.pipeline import pie_agent_config, save_trajectories, score_files, test_loader

    def run(resume: bool) -> Dict[str, Any]:
        loader, files = None, {}
        for name, variant in variants.items():
            overrides = {k: v for k, v in variant.items() if k not in ("checkpoint", "weights")}
            agent = PIEAgent(config=pie_agent_config(cfg, core["anchors"]["path"], **overrides),
                             checkpoint_path=variant_checkpoint(cfg, core, name, variant))
            agent.initialize()
            loader = loader or test_loader(cfg, agent.get_sensor_config())
            poses = [agent.compute_trajectory(loader.get_agent_input_from_token(token)).poses
                     for token in tqdm(loader.tokens, desc=f"test trajectories: {name}", unit="scene")]
            files[name] = save_trajectories(cfg.work / f"trajectories_{name}.npz", loader.tokens, poses)
        return score_files(cfg, files, resume)

    return runner.run(step, {"variants": variants}, [upstream, "metric_caches"],
                      [cfg.work / f"score_{n}_{v}" for n in variants for v in ("v2", "v1")], run,
                      title=f"extra PIE rows: {', '.join(variants)}")


def veto_rows(reranked: Dict[str, Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """``--collision-veto``'s rows from the re-ranked ones (not their HC-gated twins): each re-ranker, the ensemble
    fitted beside it, and the head's own pick (the row name without ``_reranked``), with and without the veto."""
    rows = {}
    for name, row in reranked.items():
        if name.endswith("_hc_gate"):
            continue
        ensemble = {**row, "candidate_scorer_path": str(Path(row["candidate_scorer_path"]).with_name(
            "candidate_scorer_ensemble.pt"))}
        head = {k: v for k, v in row.items() if k != "candidate_scorer_path"}
        rows.update({f"{name}_veto": {**row, "collision_veto": True}, f"{name}_ensemble": ensemble,
                     f"{name}_ensemble_veto": {**ensemble, "collision_veto": True},
                     f"{name.replace('_reranked', '')}_veto": {**head, "collision_veto": True}})
    return rows


def pdm_closed_row(cfg, core: Dict[str, Any], runner) -> Dict[str, Any]:
    """Reference row: PDM-Closed, privileged (plans on the scene's map and current objects; the metric cache's
    reference plan), scored like every other row: what a rule-based planner with perfect perception reaches."""
    from tqdm import tqdm

    from navsim_ext.agents.pdm_closed_agent import PDMClosedAgent
    from pie_agent.pipeline import save_trajectories, score_files, test_loader

    def run(resume: bool) -> Dict[str, Any]:
        agent = PDMClosedAgent()
        loader = test_loader(cfg, agent.get_sensor_config())
        poses = []
        for token in tqdm(loader.tokens, desc="test trajectories: pdm_closed", unit="scene"):
            scene = loader.get_scene_from_token(token)
            poses.append(agent.compute_trajectory(scene.get_agent_input(), scene).poses)
        files = {"pdm_closed": save_trajectories(cfg.work / "trajectories_pdm_closed.npz", loader.tokens, poses)}
        return score_files(cfg, files, resume)

    return runner.run("pdm_closed_row", {}, ["metric_caches"],
                      [cfg.work / f"score_pdm_closed_{v}" for v in ("v2", "v1")], run,
                      title="reference row: PDM-Closed (privileged)")


def variant_checkpoint(cfg, core: Dict[str, Any], name: str, variant: Dict[str, Any]) -> str:
    """The checkpoint of a row: ``variant["checkpoint"]`` or the core PIE run's; with ``variant["weights"]`` set
    (e.g. ``"current_model_state"``: the raw weights of an EMA run), that entry written as a plain state dict."""
    path = variant.get("checkpoint", core["training"]["pie"]["checkpoint"])
    if "weights" not in variant:
        return path
    import torch

    from navsim_ext.training.checkpoint import load_agent_state_dict

    plain = cfg.work / f"{name}_weights.pt"
    torch.save(load_agent_state_dict(path, key=variant["weights"]), plain)
    return str(plain)


def learning_curve(cfg, core: Dict[str, Any], runner, every: int, starts,
                   final_scores: Dict[str, Any]) -> Dict[str, Any]:
    """Score every ``every``-th kept epoch checkpoint of the PIE run like the final weights (one row per
    inference start) and join them with the final weights' rows (``final_scores``: pie, pie_t<k>) and the
    validation losses: :mod:`pie_agent.learning_curve`."""
    from pie_agent.config import PIEConfig
    from pie_agent.learning_curve import curve_points, epoch_checkpoints, select_points, val_losses_by_epoch
    from pie_agent.pipeline_train import metrics_rows

    training = core["training"]["pie"]
    kept = epoch_checkpoints(Path(training["checkpoint"]).parent)
    points = select_points(kept, every, training["steps"])
    paper = f"t{PIEConfig().inference_start_timestep}"
    others = [k for k in starts if f"t{k}" != paper]
    names = {str(p["step"]): {paper: f"pie_step{p['step']}", **{f"t{k}": f"pie_step{p['step']}_t{k}" for k in others}}
             for p in points}
    variants = {}
    for point in points:
        for label, name in names[str(point["step"])].items():
            start = {} if label == paper else {"inference_start_timestep": int(label[1:])}
            variants[name] = {"checkpoint": point["path"], **start}
    print(f"learning curve: {len(kept)} epoch checkpoints kept, scoring {len(points)} of them", file=sys.stderr)
    scores = pie_rows(cfg, core, variants, runner, "learning_curve") if variants else {}
    # the final step may end inside an epoch: label it with that epoch's index, as the checkpoint files are
    final_epoch = next((c["epoch"] for c in kept if c["step"] >= training["steps"]), training["epochs"] - 1)
    final = {"epoch": final_epoch, "step": training["steps"],
             "rows": {paper: "pie", **{f"t{k}": f"pie_t{k}" for k in others}}}
    entries = curve_points(points, {**final_scores, **scores}, names,
                           val_losses_by_epoch(metrics_rows(Path(training["output_dir"]))), final)
    return {"every": every, "kept_checkpoints": len(kept), "points": entries, "scores": scores}


def train_mlp_head(cfg, core: Dict[str, Any], runner) -> Dict[str, Any]:
    """Ablation: the same small preset and budget with the Transfuser MLP trajectory head instead of the
    truncated-diffusion head (everything else - BDM, RED, A-Head, AMI, velocity head - unchanged)."""
    from pie_agent.pipeline import TRAINED, agent_overrides, split_filter
    from pie_agent.pipeline_train import last_checkpoint, train, training_cfg

    agent, experiment = TRAINED["pie"], "pie_mlp_head"
    extra = agent_overrides(cfg, "pie", core["anchors"]["path"]) + ["+agent.config.diffusion_head=false"]

    def fit(resume: bool) -> Dict[str, Any]:
        return train(training_cfg(cfg.root, cfg.work, agent, split_filter(cfg.root, "train"), extra,
                                  resume=last_checkpoint(cfg.work, experiment) if resume else None,
                                  experiment=experiment))

    return runner.run("train_pie_mlp_head", {"overrides": extra, "seed": cfg.seed}, ["features_pie", "anchors"],
                      [cfg.work / experiment], fit, title="train PIE with the MLP head (ablation, same budget)")


def fit_diagnosis(cfg, core: Dict[str, Any], runner, samples: int = 98) -> Dict[str, Any]:
    """:func:`pie_agent.diagnostics.diagnose` (trajectory fit, agent detection, BEV segmentation) of every trained
    PIE checkpoint on ``samples`` training-log samples, on the validation logs and on those per site (all from the
    feature cache): under- or over-fitting, mode selection, and how well the perception the planner uses is learned."""
    from navsim_ext.synthetic.scene_breakdown import read_log_kinds
    from navsim_ext.training.dataset import CacheOnlyDataset
    from navsim_ext.training.log_split import split_log_names
    from navsim_ext.training.weight_averaging import RAW_WEIGHTS_KEY
    from pie_agent.agent import PIEAgent
    from pie_agent.diagnostics import diagnose
    from pie_agent.pipeline import TRAINED, pie_agent_config
    from pie_agent.pipeline_train import VAL_LOG_FRACTION
    from torch.utils.data import DataLoader

    models = {"pie": ({}, {})}  # name -> (PIEConfig overrides, variant for variant_checkpoint)
    if cfg.pie_ema_decay is not None:
        models["pie_raw"] = ({}, {"weights": RAW_WEIGHTS_KEY})
    if "pie_mlp_head" in core["training"]:
        mlp_head = core["training"]["pie_mlp_head"]["checkpoint"]
        models["pie_mlp_head"] = ({"diffusion_head": False}, {"checkpoint": mlp_head})

    def run(resume: bool) -> Dict[str, Any]:
        cache = cfg.work / f"cache_{TRAINED['pie']}"
        agents = {name: PIEAgent(config=pie_agent_config(cfg, core["anchors"]["path"], **overrides),
                                 checkpoint_path=variant_checkpoint(cfg, core, name, variant), require_map=False)
                  for name, (overrides, variant) in models.items()}
        # Both checkpoints read the same cached features: scan the cache and split its logs once.
        first = next(iter(agents.values()))
        builders = (first.get_feature_builders(), first.get_target_builders())
        train_logs, val_logs = split_log_names(CacheOnlyDataset(cache, *builders, show_progress=False).log_names,
                                               val_fraction=VAL_LOG_FRACTION)  # the split training used
        every = max(1, len(train_logs) // samples)
        kinds = read_log_kinds(cfg.root, "site")
        site = {log: kinds.get(log, "none") for log in val_logs}  # the kind of road each validation log drives on
        splits = [("train_logs", train_logs[::every][:samples]), ("val_logs", val_logs)]
        splits += [(f"val_logs site={k}", [g for g in val_logs if site[g] == k]) for k in sorted(set(site.values()))]
        datasets = {split: CacheOnlyDataset(cache, *builders, show_progress=False, log_names=logs)
                    for split, logs in splits if logs}  # a one-log world has no validation split
        report: Dict[str, Any] = {}
        for name, agent in agents.items():
            agent.initialize()
            report[name] = {split: diagnose(agent.model, DataLoader(data, batch_size=16), seed=cfg.seed)
                            for split, data in datasets.items()}
        return report

    upstream = ["train_pie"] + (["train_pie_mlp_head"] if "pie_mlp_head" in models else [])
    return runner.run("fit_diagnosis", {"samples": samples, "models": sorted(models), "perception": "by_site"},
                      upstream, [], run, title="trajectory fit and perception on training vs validation logs")
