"""PIE inside a real NAVSIM + nuplan-devkit install, end to end on a small synthetic world.

Runs NAVSIM's own entry points from a navsim checkout, with nuplan-devkit's real map API on the world's maps exported
as GeoPackages (``navsim_ext.cli.export_nuplan_maps``, logs relabelled with nuPlan location names):

1. PIE's feature and target builders on navsim's ``SceneLoader`` scenes (nuPlan's ``NuPlanMap``) against the same
   tokens through our loader on our vector maps: every tensor, largest absolute difference;
2. ``navsim/planning/script/run_training.py agent=pie_agent_small`` (our Hydra search-path plugin makes the agent
   visible), a few CPU steps: exit code, checkpoint, losses;
3. ``run_create_submission_pickle.py`` with that checkpoint: the pickle, read back with navsim's classes;
4. our metric caching and scorer on the original world score that pickle (EPDMS); the same checkpoint run through
   our loader must give the submission's trajectories;
5. NAVSIM's own ``run_metric_caching.py`` and ``run_pdm_score_one_stage.py`` on every overlapping scene window
   (``frame_interval=1``, so NAVSIM's two-frame comfort has its pairs) for PIE, NAVSIM's constant-velocity agent and
   its human agent; then our scorer on the same agents' trajectories, once on NAVSIM's caches (the scorer alone) and
   once on our caches of the original world (caching and scorer): per token and sub-score, how many agree.

Needs an environment with torch, pytorch-lightning, hydra-core and nuplan-devkit's map dependencies (see
docs/pie_agent.md "Inside a real NAVSIM install"). Writes ``bench/results/navsim_install_crosscheck.json``.

    python bench/navsim_install_crosscheck.py --navsim PATH --nuplan PATH [--scenes 12] [--work DIR]

PATH is a checkout (a folder holding ``navsim/`` or ``nuplan/``) or a bare git directory (then archived).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from code_version import code_version, repository_commit, source_folder  # noqa: E402


def run(command, env, log: Path) -> int:
    with open(log, "w") as handle:
        return subprocess.run(command, env=env, stdout=handle, stderr=subprocess.STDOUT, cwd=REPO).returncode


def builders_agree(world: Path, relabelled: Path) -> dict:
    """Features and targets of every token: navsim's loader on nuPlan's maps against ours on our vector maps."""
    from navsim.common.dataclasses import SceneFilter
    from navsim.common.dataloader import SceneLoader as NavsimSceneLoader

    from navsim_ext.common.loader import SceneLoader as OurSceneLoader
    from navsim_ext.compat import TrajectorySampling
    from pie_agent.agent import PIEAgent

    agent = PIEAgent(trajectory_sampling=TrajectorySampling(time_horizon=4, interval_length=0.5),
                     config={"preset": "small"})
    sensors = world / "sensor_blobs" / "synthetic"
    settings = dict(num_history_frames=4, num_future_frames=10, has_route=True)
    os.environ["NUPLAN_MAPS_ROOT"] = str(world / "nuplan_maps")
    navsim_loader = NavsimSceneLoader(data_path=relabelled, original_sensor_path=sensors,
                                      scene_filter=SceneFilter(**settings), sensor_config=agent.get_sensor_config())
    os.environ["NUPLAN_MAPS_ROOT"] = str(world / "maps")
    our_loader = OurSceneLoader(data_path=world / "navsim_logs" / "synthetic", original_sensor_path=sensors,
                                scene_filter=SceneFilter(**settings), sensor_config=agent.get_sensor_config())
    features, targets = agent.get_feature_builders()[0], agent.get_target_builders()[0]
    largest, map_types = {}, set()
    for token in sorted(navsim_loader.tokens):
        theirs_scene, ours_scene = navsim_loader.get_scene_from_token(token), our_loader.get_scene_from_token(token)
        map_types.add((type(theirs_scene.map_api).__name__, type(ours_scene.map_api).__name__))
        pairs = [(features.compute_features(navsim_loader.get_agent_input_from_token(token)),
                  features.compute_features(our_loader.get_agent_input_from_token(token))),
                 (targets.compute_targets(theirs_scene), targets.compute_targets(ours_scene))]
        for theirs, ours in pairs:
            for key in theirs:
                gap = float((theirs[key].double() - ours[key].double()).abs().max())
                largest[key] = max(largest.get(key, 0.0), gap)
    return {"tokens": len(navsim_loader.tokens), "same_tokens": set(navsim_loader.tokens) == set(our_loader.tokens),
            "map_types": sorted(map_types), "largest_abs_difference": largest}


SUBSCORES = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
             "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
             "history_comfort", "two_frame_extended_comfort", "score")


def read_rows(csv_path: Path) -> dict:
    """``{token: {column: float}}`` of the valid tokens of a NAVSIM-style score CSV (``read_token_table``)."""
    from navsim_ext.evaluation.compare import read_token_table

    return read_token_table(csv_path, SUBSCORES)[1]


def agreement(ours: dict, theirs: dict) -> dict:
    """Tokens both scored, and per column how many agree to 1e-6 (NaN = NaN), with the largest gap."""
    tokens = sorted(set(ours) & set(theirs))
    out = {"tokens": len(tokens), "only_ours": len(set(ours) - set(theirs)), "only_navsim": len(set(theirs) - set(ours))}
    for column in SUBSCORES:
        a = np.array([ours[t][column] for t in tokens])
        b = np.array([theirs[t][column] for t in tokens])
        both_nan = np.isnan(a) & np.isnan(b)
        gap = np.where(both_nan, 0.0, np.abs(a - b))
        gap = np.where(np.isnan(gap), np.inf, gap)
        out[column] = {"agree": int((gap < 1e-6).sum()), "max_gap": float(gap.max()) if len(gap) else 0.0}
    out["mean_score_ours"] = float(np.nanmean([ours[t]["score"] for t in tokens])) if tokens else None
    out["mean_score_navsim"] = float(np.nanmean([theirs[t]["score"] for t in tokens])) if tokens else None
    return out


def trajectory_of(agent, loader, token: str):
    """The agent's trajectory for ``token`` (privileged agents, NAVSIM's human, get the scene too)."""
    agent_input = loader.get_agent_input_from_token(token)
    if agent.requires_scene:
        return agent.compute_trajectory(agent_input, loader.get_scene_from_token(token))
    return agent.compute_trajectory(agent_input)


def official_scoring(work: Path, world: Path, relabelled: Path, navsim_root: Path, checkpoint: Path, env: dict,
                     py: str) -> dict:
    """Step 5: NAVSIM's caching + one-stage scorer against ours, for three agents, on every scene window."""
    from navsim.agents.constant_velocity_agent import ConstantVelocityAgent
    from navsim.agents.human_agent import HumanAgent
    from navsim.common.dataclasses import SceneFilter
    from navsim.common.dataloader import SceneLoader as NavsimSceneLoader

    from navsim_ext.compat import TrajectorySampling
    from navsim_ext.evaluation import PDMBackend, TrajectoryFileSource, run_evaluation
    from pie_agent.agent import PIEAgent

    split = ["train_test_split=mini", "train_test_split.data_split=synthetic_nuplan",
             "train_test_split.scene_filter.frame_interval=1"]
    navsim_env = dict(env, NUPLAN_MAPS_ROOT=str(world / "nuplan_maps"))
    cache = work / "navsim_metric_cache"
    code = run([py, str(navsim_root / "navsim/planning/script/run_metric_caching.py"), *split,
                f"metric_cache_path={cache}", "worker=sequential"], navsim_env, work / "navsim_caching.log")
    assert code == 0, (work / "navsim_caching.log").read_text()[-3000:]
    ours_cache = work / "metric_cache_all_windows"
    code = run([py, "-m", "navsim_ext.cli.run_metric_caching", "train_test_split=synthetic",
                "train_test_split.scene_filter.frame_interval=1", f"navsim_log_path={world / 'navsim_logs' / 'synthetic'}",
                f"metric_cache_path={ours_cache}"], dict(env, NUPLAN_MAPS_ROOT=str(world / "maps")), work / "ours_caching.log")
    assert code == 0, (work / "ours_caching.log").read_text()[-3000:]
    sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
    agents = {"pie_agent_small": (PIEAgent(trajectory_sampling=sampling, config={"preset": "small"},
                                           checkpoint_path=str(checkpoint)), [f"agent.checkpoint_path='{checkpoint}'"]),
              "constant_velocity_agent": (ConstantVelocityAgent(trajectory_sampling=sampling), []),
              "human_agent": (HumanAgent(trajectory_sampling=sampling), [])}
    loader = NavsimSceneLoader(data_path=relabelled, original_sensor_path=world / "sensor_blobs" / "synthetic",
                               scene_filter=SceneFilter(num_history_frames=4, num_future_frames=10, has_route=True,
                                                        frame_interval=1),
                               sensor_config=agents["pie_agent_small"][0].get_sensor_config())
    out = {"navsim_caches": len(list(cache.rglob("metric_cache.pkl"))), "scene_windows": len(loader.tokens)}
    for name, (agent, overrides) in agents.items():
        experiment = f"navsim_one_stage_{name}"
        code = run([py, str(navsim_root / "navsim/planning/script/run_pdm_score_one_stage.py"), *split,
                    f"metric_cache_path={cache}", f"agent={name}", *overrides, f"experiment_name={experiment}",
                    "worker=sequential"], navsim_env, work / f"{experiment}.log")
        assert code == 0, (work / f"{experiment}.log").read_text()[-3000:]
        navsim_rows = read_rows(sorted((work / "exp" / experiment).rglob("*.csv"))[-1])
        agent.initialize()
        tokens = sorted(loader.tokens)
        poses = np.stack([np.asarray(trajectory_of(agent, loader, t).poses) for t in tokens])
        trajectories = work / f"{name}_trajectories.npz"
        np.savez(trajectories, tokens=np.array(tokens), poses=poses, interval_length=0.5)
        entry = {}
        for label, metric_cache in (("scorer_on_navsim_caches", cache), ("ours_end_to_end", ours_cache)):
            folder = work / f"ours_{name}_{label}"
            run_evaluation(TrajectoryFileSource(str(trajectories)), metric_cache_path=str(metric_cache),
                           output_dir=str(folder), version="v2", worker="sequential", resume=False,
                           backend=PDMBackend("v2"), show_progress=False)
            entry[label] = agreement(read_rows(sorted(folder.glob("*.csv"))[-1]), navsim_rows)
        out[name] = entry
        print(name, json.dumps({k: (v["tokens"], v["score"], v["mean_score_ours"], v["mean_score_navsim"])
                                for k, v in entry.items()}), flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--navsim", type=Path, required=True, help="navsim checkout or bare git dir")
    parser.add_argument("--nuplan", type=Path, required=True, help="nuplan-devkit checkout or bare git dir")
    parser.add_argument("--scenes", type=int, default=12, help="synthetic scenes (two per log; 2 logs validate)")
    parser.add_argument("--steps", type=int, default=2, help="training batches (batch size 2)")
    parser.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary one)")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "navsim_install_crosscheck.json")
    args = parser.parse_args()
    started = time.time()
    scratch_holder = tempfile.TemporaryDirectory() if args.work is None else None
    work = Path(scratch_holder.name) if scratch_holder else args.work
    work.mkdir(parents=True, exist_ok=True)
    navsim_root = source_folder(args.navsim, "navsim", work)
    nuplan_root = source_folder(args.nuplan, "nuplan", work)
    sys.path[:0] = [str(nuplan_root), str(navsim_root), str(REPO)]
    world = work / "world"
    env = dict(os.environ, NUPLAN_DATA_STORE="local", OPENSCENE_DATA_ROOT=str(world),
               NAVSIM_EXP_ROOT=str(work / "exp"), NAVSIM_DEVKIT_ROOT=str(navsim_root),
               PYTHONPATH=os.pathsep.join([str(nuplan_root), str(navsim_root), str(REPO)]))
    os.environ.update({k: env[k] for k in ("NUPLAN_DATA_STORE", "OPENSCENE_DATA_ROOT", "NAVSIM_EXP_ROOT")})
    result = {"python": platform.python_version(), "navsim_source": str(args.navsim), "nuplan_source": str(args.nuplan),
              "navsim_commit": repository_commit(args.navsim), "nuplan_commit": repository_commit(args.nuplan),
              "code": code_version()}

    # 0. the world, its nuPlan-format maps and the relabelled logs
    py = sys.executable
    assert run([py, "-m", "navsim_ext.cli.synthetic", "--out", str(world), "--scenes", str(args.scenes), "--seed", "0",
                "--scenes-per-log", "2"],
               env, work / "world.log") == 0, (work / "world.log").read_text()[-2000:]
    relabelled = world / "navsim_logs" / "synthetic_nuplan"
    assert run([py, "-m", "navsim_ext.cli.export_nuplan_maps", "--maps", str(world / "maps"), "--out",
                str(world / "nuplan_maps"), "--logs", str(world / "navsim_logs" / "synthetic"), "--logs-out",
                str(relabelled)], env, work / "export.log") == 0, (work / "export.log").read_text()[-2000:]
    (world / "sensor_blobs" / "synthetic_nuplan").symlink_to("synthetic")

    # 1. the builders on navsim's scenes and nuPlan's maps (navsim reads NUPLAN_MAPS_ROOT once, when imported)
    os.environ["NUPLAN_MAPS_ROOT"] = str(world / "nuplan_maps")
    import pytorch_lightning
    import torch
    import hydra

    result["versions"] = {"torch": torch.__version__, "pytorch_lightning": pytorch_lightning.__version__,
                          "hydra": hydra.__version__}
    result["builders"] = builders_agree(world, relabelled)
    print("builders:", json.dumps(result["builders"]), flush=True)

    # 2. NAVSIM's run_training.py
    logs = sorted(p.stem for p in relabelled.glob("*.pkl"))
    navsim_env = dict(env, NUPLAN_MAPS_ROOT=str(world / "nuplan_maps"))
    common = ["train_test_split=mini", "train_test_split.data_split=synthetic_nuplan"]
    training = [py, str(navsim_root / "navsim/planning/script/run_training.py"), "agent=pie_agent_small",
                "experiment_name=pie_install_check", *common, f"train_logs=[{','.join(logs[:-2])}]",
                f"val_logs=[{','.join(logs[-2:])}]", "trainer.params.max_epochs=1",
                f"trainer.params.limit_train_batches={args.steps}", "trainer.params.limit_val_batches=1",
                "trainer.params.accelerator=cpu", "trainer.params.strategy=auto", "trainer.params.precision=32-true",
                "dataloader.params.batch_size=2", "dataloader.params.num_workers=0",
                "dataloader.params.pin_memory=false", "dataloader.params.prefetch_factor=null",
                f"cache_path={work / 'exp' / 'training_cache'}"]
    t0 = time.time()
    code = run(training, navsim_env, work / "training.log")
    checkpoints = sorted((work / "exp" / "pie_install_check").rglob("*.ckpt"))
    result["navsim_run_training"] = {"exit_code": code, "checkpoints": len(checkpoints),
                                     "seconds": round(time.time() - t0, 1)}
    assert code == 0 and checkpoints, (work / "training.log").read_text()[-3000:]
    state = torch.load(checkpoints[-1], map_location="cpu", weights_only=False)
    result["navsim_run_training"].update({"global_step": int(state["global_step"]),
                                          "state_dict_tensors": len(state["state_dict"])})
    print("training:", json.dumps(result["navsim_run_training"]), flush=True)

    # 3. NAVSIM's run_create_submission_pickle.py (the one-stage split needs an empty second-stage token list)
    submission_cmd = [py, str(navsim_root / "navsim/planning/script/run_create_submission_pickle.py"),
                      "agent=pie_agent_small", f"agent.checkpoint_path='{checkpoints[-1]}'",
                      "experiment_name=pie_install_submission", *common,
                      "+train_test_split.scene_filter.reactive_synthetic_initial_tokens=[]", "team_name=pie",
                      "authors=pie", "email=pie@example.org", "institution=none", "country=none"]
    code = run(submission_cmd, navsim_env, work / "submission.log")
    pickles = sorted((work / "exp" / "pie_install_submission").rglob("submission.pkl"))
    assert code == 0 and pickles, (work / "submission.log").read_text()[-3000:]
    with open(pickles[-1], "rb") as handle:
        submission = pickle.load(handle)  # our own file of this run, read with navsim's real classes
    predictions = submission["first_stage_predictions"][0]
    result["navsim_submission"] = {"exit_code": code, "tokens": len(predictions),
                                   "trajectory_class": type(next(iter(predictions.values()))).__module__}

    # 4. our metric caching + scorer on the original world; the same checkpoint through our loader
    our_env = dict(env, NUPLAN_MAPS_ROOT=str(world / "maps"))
    caching = [py, "-m", "navsim_ext.cli.run_metric_caching", "train_test_split=synthetic",
               f"navsim_log_path={world / 'navsim_logs' / 'synthetic'}", f"metric_cache_path={work / 'metric_cache'}"]
    assert run(caching, our_env, work / "caching.log") == 0, (work / "caching.log").read_text()[-2000:]
    scoring = [py, "-m", "navsim_ext.cli.run_pdm_score_from_submission", f"submission_file_path={pickles[-1]}",
               f"metric_cache_path={work / 'metric_cache'}", "use_split=false", f"output_dir={work / 'scores'}"]
    assert run(scoring, our_env, work / "scoring.log") == 0, (work / "scoring.log").read_text()[-2000:]
    summary = json.loads((work / "scores" / "summary.json").read_text())
    result["our_scoring"] = {k: summary.get(k) for k in ("score", "num_valid", "num_failed")}
    os.environ["NUPLAN_MAPS_ROOT"] = str(world / "maps")
    from navsim_ext.common.loader import SceneLoader as OurSceneLoader
    from navsim.common.dataclasses import SceneFilter
    from navsim_ext.compat import TrajectorySampling
    from pie_agent.agent import PIEAgent

    agent = PIEAgent(trajectory_sampling=TrajectorySampling(time_horizon=4, interval_length=0.5),
                     config={"preset": "small"}, checkpoint_path=str(checkpoints[-1]))
    agent.initialize()
    loader = OurSceneLoader(data_path=world / "navsim_logs" / "synthetic", scene_filter=SceneFilter(
        num_history_frames=4, num_future_frames=10, has_route=True),
        original_sensor_path=world / "sensor_blobs" / "synthetic", sensor_config=agent.get_sensor_config())
    gaps = [float(np.abs(np.asarray(agent.compute_trajectory(loader.get_agent_input_from_token(t)).poses)
                         - np.asarray(predictions[t].poses)).max()) for t in sorted(predictions)]
    result["trajectories_our_loader_vs_submission_max_abs"] = max(gaps)
    result["official_scoring"] = official_scoring(work, world, relabelled, navsim_root, checkpoints[-1], env, py)
    result["seconds"] = round(time.time() - started, 1)
    print(json.dumps({k: result[k] for k in ("navsim_submission", "our_scoring",
                                             "trajectories_our_loader_vs_submission_max_abs")}), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, sort_keys=True))
    print(f"wrote {args.out} ({result['seconds']} s)")
    if scratch_holder:
        scratch_holder.cleanup()


if __name__ == "__main__":
    main()
