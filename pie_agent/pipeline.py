"""The learning pipeline on the synthetic world, as resumable steps (shared by ``bench/learning.py`` and the demo).

world (train + held-out test logs) -> anchors (k-means per command on the training logs) -> metric caches (v2
for EPDMS, v1 for PDMS) of the test logs -> feature cache + training of the ego-status MLP -> feature cache +
training of PIE under a wall-time budget -> one pass over the test scenes writing every agent's trajectories
(constant velocity, ego MLP, PIE, human log replay) and the A-Head's confusion matrix -> EPDMS and PDMS of each
trajectories file with our scorer. Every step is a :class:`pie_agent.pipeline_steps.StepRunner` step: a second
run reuses finished work, a killed run resumes, a changed setting redoes that step and everything after it.

Layout under ``out``: ``world/`` (OpenScene files, maps, splits), ``runs/`` (anchors, caches, checkpoints,
trajectories, scores), ``steps/`` (stamps).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import yaml

from navsim_ext.pdm.pdm_closed import PDM_CLOSED_REVISION
from pie_agent.config import PIEConfig
from pie_agent.pipeline_steps import StepRunner
from pie_agent.pipeline_train import (
    PRECISIONS, cache_features, ego_mlp_overrides, last_checkpoint, pie_overrides, train, training_cfg,
)

AGENTS = ("constant_velocity", "ego_status_mlp", "pie", "human")
TRAINED = {"ego_status_mlp": "ego_status_mlp_agent", "pie": "pie_agent_small"}  # name -> Hydra agent config
SMALL_SPLIT_TOKENS = 100  # below this, scoring/caching run in-process: a spawned pool's start-up costs more
CORE_STEPS = 9
# PIEConfig fields that the pipeline itself sets (--pie-config refuses them)
PIPELINE_SET_FIELDS = {"anchor_path": "the anchors step", "lr": "--pie-lr",
                       "motion_lidar_frames_back": "--motion-lidar-frames-back"}


def yaml_config_fields() -> List[str]:
    """Keys of the ``config`` node of PIE's training YAML (``pie_agent/configs/agent/<TRAINED['pie']>.yaml``)."""
    import pie_agent.configs

    path = Path(pie_agent.configs.__file__).parent / "agent" / f"{TRAINED['pie']}.yaml"
    return list(yaml.safe_load(path.read_text())["config"])


@dataclass
class PipelineConfig:
    """Settings of the core pipeline (CLI flags of ``bench/learning.py`` and the demo)."""

    out: str
    train_scenes: int = 2000
    test_scenes: int = 300
    seed: int = 0
    image_size: str = "320x180"
    test_maps: str = ""
    # > 0: the test scenes are drawn among the world's first test_pool scenes (one scene per log), so a world with
    # more training scenes keeps a smaller one's test split and training scenes (data scaling, paired test rows)
    test_pool: int = 0
    sensor_frames: str = "history"  # sensors of history frames only: the agents read the current frame
    workers: int = 2
    pie_preset: str = "small"
    pie_minutes: float = 60.0
    pie_batch_size: int = 8
    pie_lr: float = 2e-4
    pie_steps: int = 0  # > 0: a step budget with warm-up + cosine lr instead of the pie_minutes wall-time budget
    pie_warmup_steps: int = 0
    pie_precision: str = "auto"  # Lightning precision of PIE training; auto = bf16-mixed where the CPU has bf16
    pie_gradient_clip: float = 0.0  # > 0: clip PIE's global gradient norm (Lightning gradient_clip_val)
    pie_ema_decay: Optional[float] = None  # EMA of PIE's weights from the end of warm-up (training ema_decay)
    pie_config: Tuple[str, ...] = ()  # "field=value" PIEConfig overrides of PIE's training, e.g. loss weights
    pie_seed: Optional[int] = None  # seed of PIE's training (default: default_training.yaml's 0); not the world's
    pie_keep_checkpoints: bool = False  # keep every epoch's checkpoint of PIE's training (learning curve)
    ego_epochs: int = 50
    scorer_world_scenes: int = 0  # > 0: the re-ranker also learns from a second world of this many scenes
    motion_lidar_frames_back: int = 0  # > 0: the re-ranker also reads that earlier LiDAR frame (pie_agent.lidar_motion)

    def __post_init__(self) -> None:
        if self.train_scenes < 1 or self.test_scenes < 1:
            raise ValueError(f"need at least one training and one test scene, got {self.train_scenes} / {self.test_scenes}")
        if self.pie_steps < 0 or self.pie_warmup_steps < 0:
            raise ValueError(f"--pie-steps / --pie-warmup-steps must be >= 0, got {self.pie_steps} / {self.pie_warmup_steps}")
        if self.pie_minutes <= 0:
            raise ValueError(f"--pie-minutes must be positive, got {self.pie_minutes}")
        if self.scorer_world_scenes < 0:
            raise ValueError(f"--scorer-world-scenes must be >= 0, got {self.scorer_world_scenes}")
        if not 0 <= self.motion_lidar_frames_back <= 3:
            raise ValueError(f"--motion-lidar-frames-back must be in [0, 3] (4 history frames), got "
                             f"{self.motion_lidar_frames_back}")
        if self.pie_gradient_clip < 0:
            raise ValueError(f"--pie-gradient-clip must be >= 0, got {self.pie_gradient_clip}")
        if self.pie_precision not in ("auto", *PRECISIONS):
            raise ValueError(f"--pie-precision must be auto or one of {PRECISIONS}, got {self.pie_precision!r}")
        if self.pie_ema_decay is not None and not 0.0 <= self.pie_ema_decay < 1.0:
            raise ValueError(f"--pie-ema-decay must be in [0, 1), got {self.pie_ema_decay}")
        fields = set(PIEConfig.__dataclass_fields__)
        for item in self.pie_config:
            name = item.split("=", 1)[0]
            if "=" not in item or name not in fields:
                raise ValueError(f"--pie-config {item!r}: expected FIELD=VALUE with FIELD a PIEConfig field")
            if name in PIPELINE_SET_FIELDS:
                raise ValueError(f"--pie-config {item!r}: {name} is set by {PIPELINE_SET_FIELDS[name]}")
        if self.test_pool and (self.test_maps or not self.test_scenes <= self.test_pool
                               <= self.train_scenes + self.test_scenes):
            raise ValueError(f"--test-pool {self.test_pool}: must lie in [--test-scenes, --train-scenes + "
                             f"--test-scenes] = [{self.test_scenes}, {self.train_scenes + self.test_scenes}] and "
                             "not be combined with --test-maps")
        if self.sensor_frames not in ("all", "history"):
            raise ValueError(f"--sensor-frames must be 'all' or 'history', got {self.sensor_frames!r}")

    def reranker_agent_overrides(self) -> Dict[str, Any]:
        """PIEConfig fields of the agents that collect or use the re-ranker's candidates (not PIE's training):
        ``motion_lidar_frames_back`` when set, else nothing."""
        return {"motion_lidar_frames_back": self.motion_lidar_frames_back} if self.motion_lidar_frames_back else {}

    @property
    def root(self) -> Path:
        return Path(self.out).resolve() / "world"

    @property
    def work(self) -> Path:
        return Path(self.out).resolve() / "runs"

    def world_settings(self) -> Dict[str, Any]:
        # "split": exact test-log counts (worlds written with the older hash-fraction split are regenerated);
        # test_pool only when set, so the worlds written before it existed keep their step key
        pool = {"test_pool": self.test_pool} if self.test_pool else {}
        return {"split": "exact_count", **{k: getattr(self, k) for k in ("train_scenes", "test_scenes", "seed",
                                                                          "image_size", "test_maps", "sensor_frames")},
                **pool}


def split_filter(root: Path, name: str) -> Dict[str, Any]:
    """The scene filter mapping of ``world/splits/synthetic_<name>.yaml``."""
    path = Path(root) / "splits" / f"synthetic_{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"split file {path} is missing: the world at {root} is incomplete (rerun with --fresh)")
    return yaml.safe_load(path.read_text())


def generate_world(cfg: PipelineConfig) -> Dict[str, Any]:
    """Write the world (deterministic per seed, so a resumed run overwrites identical files)."""
    from navsim_ext.synthetic.cameras import parse_image_size
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    total = cfg.train_scenes + cfg.test_scenes
    generate(GeneratorConfig(out_dir=str(cfg.root), num_scenes=total, seed=cfg.seed,
                             image_size=parse_image_size(cfg.image_size), test_fraction=cfg.test_scenes / total,
                             test_logs=None if cfg.test_maps else cfg.test_scenes,
                             test_maps=tuple(m for m in cfg.test_maps.split(",") if m),
                             test_pool=cfg.test_pool or None, sensor_frames=cfg.sensor_frames),
             workers=cfg.workers, progress=True)
    world = json.loads((cfg.root / "metadata" / "summary.json").read_text())
    return {"scenes": world.get("num_scenes"), "logs": world.get("num_logs"),
            "split_counts": world.get("counts", {}).get("split")}


def cluster_anchors(cfg: PipelineConfig) -> Dict[str, Any]:
    """k = 20 anchors per command over the training logs -> ``runs/anchors.npz`` + ``runs/anchors.png``."""
    from navsim_ext.compat import SceneFilter, SceneLoader, SensorConfig
    from pie_agent.anchor_clustering import (cluster_anchor_sets, plot_anchor_sets, save_anchor_sets,
                                             trajectories_from_loader)

    train_filter = split_filter(cfg.root, "train")
    anchor_filter = SceneFilter(num_history_frames=4, num_future_frames=8, frame_interval=1, has_route=False,
                                log_names=train_filter["log_names"])
    loader = SceneLoader(cfg.root / "navsim_logs" / "synthetic", cfg.root / "sensor_blobs" / "synthetic",
                         anchor_filter, sensor_config=SensorConfig.build_no_sensors())
    anchor_sets = cluster_anchor_sets(*trajectories_from_loader(loader), k=20, seed=cfg.seed, fill_small_groups=True)
    path = save_anchor_sets(anchor_sets, str(cfg.work / "anchors.npz"))
    counts = dict(zip(("left", "straight", "right", "all"), anchor_sets["counts"].tolist()))
    picture = plot_anchor_sets(anchor_sets, str(cfg.work / "anchors.png"),
                               title=f"anchors: k-means k=20 per command over {counts['all']} training trajectories")
    return {"path": path, "picture": picture, "counts": counts}


def test_split(cfg: PipelineConfig):
    from navsim_ext.evaluation import SceneSplit

    return SceneSplit(navsim_log_path=str(cfg.root / "navsim_logs" / "synthetic"),
                      scene_filter=split_filter(cfg.root, "test"))


def scoring_pool(cfg: PipelineConfig, tokens: int) -> str:
    """Worker kind for scoring ``tokens`` scenes: a process pool unless one worker is asked for or the split is small."""
    return "sequential" if cfg.workers <= 1 or tokens < SMALL_SPLIT_TOKENS else "process"


def build_metric_caches(cfg: PipelineConfig) -> Dict[str, Any]:
    """v2 and v1 metric caches of the test split (existing cache files are kept, so a resume continues)."""
    from navsim_ext.pdm.caching import cache_split

    split = test_split(cfg)
    worker = scoring_pool(cfg, cfg.test_scenes)
    out = {}
    for version in ("v2", "v1"):
        path = cfg.work / f"metric_cache_{version}"
        summary = cache_split(split, str(path), worker=worker, num_workers=cfg.workers, version=version)
        if summary["failed"]:
            raise RuntimeError(f"metric caching {version} failed for {len(summary['failed'])} scenes: "
                               f"{dict(list(summary['failed'].items())[:3])}")
        out[version] = {"path": str(path), "built": summary["built"], "kept": summary["kept"]}
    return out


# --pie-config fields that change PIE's cached features or targets (part of the feature step's key when set)
FEATURE_FIELDS = ("ground_projection", "ground_height", "earlier_lidar_input", "bev_radius", "lidar_resolution",
                  "camera_height", "camera_width", "bev_semantic_height", "bev_semantic_width", "num_bounding_boxes",
                  "bev_road_target", "lidar_height_bands")


def feature_inputs(cfg: PipelineConfig) -> List[str]:
    """The ``--pie-config`` items that change what PIE's feature / target builders write, in the given order."""
    return [item for item in cfg.pie_config if item.split("=", 1)[0] in FEATURE_FIELDS]


def agent_overrides(cfg: PipelineConfig, name: str, anchors: str) -> List[str]:
    if name == "ego_status_mlp":
        return ego_mlp_overrides(cfg.ego_epochs)
    # "+" adds a key the agent YAML's config node lacks; "++" overrides one it has (Hydra refuses "+" there)
    in_yaml = yaml_config_fields() if cfg.pie_config else []
    extra = [f"{'++' if item.split('=', 1)[0] in in_yaml else '+'}agent.config.{item}" for item in cfg.pie_config]
    # listed only when set: runs made before these options keep their step keys
    if cfg.pie_ema_decay is not None:
        extra += [f"ema_decay={cfg.pie_ema_decay}", f"ema_start_step={cfg.pie_warmup_steps}"]
    if cfg.pie_seed is not None:
        extra.append(f"seed={cfg.pie_seed}")
    return pie_overrides(cfg.pie_preset, anchors, cfg.pie_lr, cfg.pie_minutes, cfg.pie_batch_size,
                         steps=cfg.pie_steps, warmup_steps=cfg.pie_warmup_steps, precision=cfg.pie_precision,
                         gradient_clip=cfg.pie_gradient_clip, keep_checkpoints=cfg.pie_keep_checkpoints) + extra


def pie_agent_config(cfg: PipelineConfig, anchors: str, **extra: Any) -> Dict[str, Any]:
    """The PIEConfig mapping PIE was trained with - preset, anchors and every ``--pie-config`` override (values
    parsed as Hydra does, by YAML) - updated by ``extra``: what the evaluation agents must be built with, since
    overrides such as ``ground_projection`` change the network's layout."""
    import yaml

    values: Dict[str, Any] = {"preset": cfg.pie_preset, "anchor_path": anchors}
    for item in cfg.pie_config:
        name, value = item.split("=", 1)
        values[name] = yaml.safe_load(value)
    values.update(extra)
    return values


def build_agents(checkpoints: Dict[str, str], pie_config: Dict[str, Any]) -> Dict[str, Any]:
    """Constant velocity, the trained ego MLP and the trained PIE (``pie_config``: :func:`pie_agent_config`),
    initialised on CPU."""
    from navsim_ext.agents.constant_velocity_agent import ConstantVelocityAgent
    from navsim_ext.agents.ego_status_mlp_agent import EgoStatusMLPAgent
    from pie_agent.agent import PIEAgent

    agents: Dict[str, Any] = {"constant_velocity": ConstantVelocityAgent(),
                              "ego_status_mlp": EgoStatusMLPAgent(checkpoint_path=checkpoints["ego_status_mlp"]),
                              "pie": PIEAgent(config=pie_config, checkpoint_path=checkpoints["pie"])}
    for agent in agents.values():
        agent.initialize()
    return agents


def test_loader(cfg: PipelineConfig, sensor_config):
    """SceneLoader over the world's test split."""
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader

    return SceneLoader(cfg.root / "navsim_logs" / "synthetic", cfg.root / "sensor_blobs" / "synthetic",
                       instantiate(split_filter(cfg.root, "test")), sensor_config=sensor_config)


def save_trajectories(path: Path, tokens: List[str], poses: List[np.ndarray]) -> str:
    """A trajectories file (``tokens``, ``poses`` (N, 8, 3), ``interval_length``) as the scoring CLI reads it."""
    np.savez(path, tokens=np.asarray(tokens), poses=np.stack(poses).astype(np.float64), interval_length=0.5)
    return str(path)


def test_trajectories(cfg: PipelineConfig, agents: Dict[str, Any]) -> Dict[str, Any]:
    """One pass over the test scenes: every agent's trajectories ``.npz`` + the A-Head's accuracy."""
    from tqdm import tqdm

    from pie_agent.targets import action_label

    loader = test_loader(cfg, agents["pie"].get_sensor_config())  # PIE's frames cover the other agents' current one
    poses: Dict[str, List[np.ndarray]] = {name: [] for name in AGENTS}
    inference_s = {name: 0.0 for name in AGENTS}
    confusion = np.zeros((3, 3), dtype=np.int64)  # rows: command, columns: A-Head argmax
    labels: List[int] = []
    for token in tqdm(loader.tokens, desc="test trajectories", unit="scene"):
        scene = loader.get_scene_from_token(token)
        agent_input = scene.get_agent_input()
        for name in ("constant_velocity", "ego_status_mlp"):
            start = time.perf_counter()
            poses[name].append(agents[name].compute_trajectory(agent_input).poses)
            inference_s[name] += time.perf_counter() - start
        start = time.perf_counter()
        prediction = agents["pie"].predict(agent_input)
        inference_s["pie"] += time.perf_counter() - start
        poses["pie"].append(prediction["trajectory"])
        poses["human"].append(scene.get_future_trajectory(8).poses)
        label = action_label(scene.frames[scene.scene_metadata.num_history_frames - 1].ego_status.driving_command)
        labels.append(label)
        if label >= 0:
            confusion[label, int(np.argmax(prediction["action_logits"]))] += 1
    files = {name: save_trajectories(cfg.work / f"trajectories_{name}.npz", loader.tokens, poses[name])
             for name in AGENTS}
    known = int(confusion.sum())
    return {"files": files, "tokens": len(loader.tokens),
            "test_tokens": list(loader.tokens), "command_labels": labels,  # per token: 0 left, 1 straight, 2 right, -1 unknown
            "inference_s_per_scene": {k: round(v / max(1, len(loader.tokens)), 4) for k, v in inference_s.items()},
            "action_head": {"accuracy": float(np.trace(confusion) / known) if known else None, "scenes": known,
                            "confusion_rows_command_cols_prediction": confusion.tolist(),
                            "classes": ["left", "straight", "right"]}}


def score_files(cfg: PipelineConfig, files: Dict[str, str], resume: bool) -> Dict[str, Any]:
    """EPDMS (v2) and PDMS (v1) of every trajectories file over the test split; a resume continues the journals."""
    from navsim_ext.evaluation import PDMBackend, TrajectoryFileSource, run_evaluation

    split = test_split(cfg)
    worker = scoring_pool(cfg, cfg.test_scenes)
    scores: Dict[str, Any] = {name: {} for name in files}
    for version in ("v2", "v1"):
        for name, path in files.items():
            print(f"  scoring {name} ({'EPDMS' if version == 'v2' else 'PDMS'})", file=sys.stderr, flush=True)
            with contextlib.redirect_stdout(io.StringIO()):  # keep the progress bar (stderr), not 8 breakdowns
                result = run_evaluation(TrajectoryFileSource(path), metric_cache_path=str(cfg.work / f"metric_cache_{version}"),
                                        output_dir=str(cfg.work / f"score_{name}_{version}"), version=version,
                                        split=split, worker=worker, num_workers=cfg.workers, resume=resume,
                                        backend=PDMBackend(version), show_progress=True)
            summary = result.summary
            scores[name]["EPDMS" if version == "v2" else "PDMS"] = {
                "score": summary["score"], "subscores": summary["subscores"], "valid": summary["num_valid"],
                "failed": summary["num_failed"]}
    return scores


def run_core(cfg: PipelineConfig, runner: StepRunner) -> Dict[str, Any]:
    """The nine core steps; returns {world, anchors, metric_caches, training, test, scores}."""
    os.environ["NUPLAN_MAPS_ROOT"] = str(cfg.root / "maps")
    from navsim_ext.common.map_api import clear_map_cache

    clear_map_cache()  # maps of another world may be cached by name in this process
    cfg.work.mkdir(parents=True, exist_ok=True)
    world = runner.run("world", cfg.world_settings(), [], [cfg.root], lambda resume: generate_world(cfg),
                       title=f"generate world ({cfg.train_scenes} train + {cfg.test_scenes} test scenes)")
    anchors = runner.run("anchors", {"k": 20}, ["world"], [cfg.work / "anchors.npz", cfg.work / "anchors.png"],
                         lambda resume: cluster_anchors(cfg), title="cluster anchors")
    # keyed on the planner's revision: its plan is every score's EP normaliser, so older caches are rebuilt
    caches = runner.run("metric_caches", {"pdm_closed_revision": PDM_CLOSED_REVISION}, ["world"],
                        [cfg.work / "metric_cache_v2", cfg.work / "metric_cache_v1"],
                        lambda resume: build_metric_caches(cfg), title="metric caches (v2, v1) of the test split")
    train_filter = split_filter(cfg.root, "train")
    training: Dict[str, Any] = {}
    for name, agent in TRAINED.items():
        def features(resume: bool, agent: str = agent, name: str = name) -> Dict[str, Any]:
            hydra_cfg = training_cfg(cfg.root, cfg.work, agent, train_filter, agent_overrides(cfg, name, anchors["path"]))
            return cache_features(hydra_cfg, cfg.workers if name == "pie" else 0)

        settings = {"agent": agent, "preset": cfg.pie_preset if name == "pie" else None}
        inputs = feature_inputs(cfg) if name == "pie" else []
        if inputs:  # only when set: caches of runs made before keep their step keys
            settings["inputs"] = inputs
        cached = runner.run(f"features_{name}", settings, ["world"], [cfg.work / f"cache_{agent}"], features,
                            title=f"feature cache: {name}")

        def fit(resume: bool, agent: str = agent, name: str = name) -> Dict[str, Any]:
            ckpt = last_checkpoint(cfg.work, agent) if resume else None
            return train(training_cfg(cfg.root, cfg.work, agent, train_filter, agent_overrides(cfg, name, anchors["path"]),
                                      resume=ckpt))

        settings = {"overrides": agent_overrides(cfg, name, anchors["path"]), "seed": cfg.seed}
        budget = (f" ({cfg.pie_steps} steps)" if cfg.pie_steps else f" ({cfg.pie_minutes:g} min budget)") \
            if name == "pie" else f" ({cfg.ego_epochs} epochs)"
        trained = runner.run(f"train_{name}", settings, [f"features_{name}", "anchors"], [cfg.work / agent], fit,
                             title=f"train {name}{budget}")
        training[name] = {**trained, "caching_s": cached.get("caching_s")}

    def trajectories(resume: bool) -> Dict[str, Any]:
        checkpoints = {name: training[name]["checkpoint"] for name in TRAINED}
        return test_trajectories(cfg, build_agents(checkpoints, pie_agent_config(cfg, anchors["path"])))

    passes = runner.run("test_trajectories", {"agents": list(AGENTS)}, ["train_ego_status_mlp", "train_pie"],
                        [cfg.work / f"trajectories_{name}.npz" for name in AGENTS], trajectories,
                        title="test pass: trajectories of every agent")
    scores = runner.run("score", {"versions": ["v2", "v1"]}, ["metric_caches", "test_trajectories"],
                        [cfg.work / f"score_{name}_{v}" for name in AGENTS for v in ("v2", "v1")],
                        lambda resume: score_files(cfg, passes["files"], resume), title="score EPDMS + PDMS")
    return {"world": world, "anchors": anchors, "metric_caches": caches, "training": training, "test": passes,
            "scores": scores}


def config_dict(cfg: PipelineConfig) -> Dict[str, Any]:
    return asdict(cfg)


__all__ = ["PipelineConfig", "run_core", "AGENTS", "TRAINED", "CORE_STEPS", "split_filter", "agent_overrides",
           "test_loader", "save_trajectories",
           "generate_world", "cluster_anchors", "build_metric_caches", "build_agents", "pie_agent_config",
           "test_trajectories", "score_files", "test_split", "config_dict"]
