"""Where one PIE training step spends its time on the CPU, for any recipe (``--config FIELD=VALUE``).

A small synthetic world (``--scenes`` one-scene logs at the bench's image size) is generated in a temporary
folder, PIE's own feature and target builders turn its scenes into one batch of ``--batch`` samples, and the
step the Lightning module runs (forward, ``pie_loss``, backward, AdamW) is timed ``--steps`` times after
``--warmup`` steps, the recipes round-robin: wall time of each phase, the forward of every top-level block
(forward hooks; means over the timed steps), and the ``--top-ops`` operators with the most self CPU time over one
profiled step (``torch.profiler``). It also times what the training data loader does per batch: reading the
batch's cache files (gzip + pickle) and collating them.
Writes ``bench/results/training_step_profile_<--name>.json``. Numbers are of this machine and its load: compare
recipes within one run of the script (``--compare``), never across machines.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
import yaml
from torch.utils.data import default_collate
from tqdm import tqdm

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from pie_agent import PIEConfig  # noqa: E402
from pie_agent.agent import PIEAgent  # noqa: E402
from pie_agent.pipeline_train import cpu_has_bf16_kernels, cpu_model  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
# The learning bench's best perception recipe (sessions 27-31), as its --pie-config flags.
PERCEPTION_RECIPE = ("ground_projection=true", "bev_radius=64", "bev_fpn_lateral=true", "bev_semantic_front_crop=true",
                     "dense_agent_head=true", "earlier_lidar_input=2", "lidar_height_bands=[0.2,2.5,100]",
                     "dense_head_channels=64", "dense_head_convs=2", "dense_agent_weight=10")


def parse_overrides(items: Sequence[str]) -> Dict[str, Any]:
    """``FIELD=VALUE`` strings -> PIEConfig overrides (values parsed by YAML, as Hydra does); unknown fields fail."""
    fields = set(PIEConfig.__dataclass_fields__)
    values: Dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"--config {item!r}: expected FIELD=VALUE with FIELD a PIEConfig field")
        values[name] = yaml.safe_load(value)
    return values


def make_world(root: Path, scenes: int, image_size: str, seed: int) -> Path:
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    width, height = (int(v) for v in image_size.lower().split("x"))
    generate(GeneratorConfig(out_dir=str(root), num_scenes=scenes, seed=seed, image_size=(width, height)),
             progress=False)
    return root


def recipe_dataset(config: PIEConfig, world: Path, cache: Path):
    """The world's scenes through PIE's builders into a feature cache at ``cache``, as training caches them
    (``navsim_ext.training.dataset.Dataset``; reading a sample back is the data loader's work)."""
    from navsim_ext.common.map_api import clear_map_cache
    from navsim_ext.compat import SceneFilter, SceneLoader
    from navsim_ext.training.dataset import Dataset

    agent = PIEAgent(config=config)
    os.environ["NUPLAN_MAPS_ROOT"] = str(world / "maps")
    clear_map_cache()
    scene_filter = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1, has_route=False)
    loader = SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic", scene_filter,
                         sensor_config=agent.get_sensor_config())
    return Dataset(loader, agent.get_feature_builders(), agent.get_target_builders(), cache_path=str(cache),
                   show_progress=False)


def load_batch(dataset, batch: int) -> Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]:
    """The first ``batch`` samples read from the cache and collated as the training DataLoader does."""
    return default_collate([dataset[index] for index in range(batch)])


def time_loading(dataset, batch: int) -> Dict[str, float]:
    """Reading and collating one batch from the cache (median of 3), and the bytes of a sample on disk (mean over
    the cached scenes) and in memory."""
    times = []
    for _ in range(3):
        start = time.perf_counter()
        features, targets = load_batch(dataset, batch)
        times.append((time.perf_counter() - start) * 1e3)
    files = [path.stat().st_size for path in Path(dataset.cache_path).rglob("*.gz")]
    raw = sum(t.numel() * t.element_size() for part in (features, targets) for t in part.values()) / batch
    return {"load_collate_ms_median": statistics.median(times),
            "cache_bytes_per_sample": int(sum(files) / len(dataset)), "raw_bytes_per_sample": int(raw)}


class BlockTimer:
    """Forward wall time of each named child of ``module`` (hooks; nested blocks are inside their parent's)."""

    def __init__(self, module: torch.nn.Module, prefix: str = "") -> None:
        self.totals: Dict[str, float] = {}
        self._starts: Dict[str, float] = {}
        self.handles = []
        for name, child in module.named_children():
            full = f"{prefix}{name}"
            self.handles.append(child.register_forward_pre_hook(self._pre(full)))
            self.handles.append(child.register_forward_hook(self._post(full)))

    def _pre(self, name: str):
        def hook(module, inputs):
            self._starts[name] = time.perf_counter()
        return hook

    def _post(self, name: str):
        def hook(module, inputs, output):
            self.totals[name] = self.totals.get(name, 0.0) + (time.perf_counter() - self._starts.pop(name)) * 1e3
        return hook

    def remove(self) -> None:
        for handle in self.handles:
            handle.remove()


class RecipeStep:
    """One recipe's model, optimiser and batch, stepped as the Lightning module steps; ``bf16``: forward and
    loss under CPU bf16 autocast, as Lightning's ``bf16-mixed`` runs them."""

    PHASES = ("forward", "loss", "backward", "optimiser", "step")

    def __init__(self, overrides: Dict[str, Any], config: PIEConfig, dataset, batch: int, bf16: bool = False) -> None:
        from pie_agent.model.pie import PIEModel

        if len(dataset) < batch:
            raise ValueError(f"--scenes gave {len(dataset)} samples, fewer than --batch {batch}")
        self.overrides, self.config, self.dataset, self.batch, self.bf16 = overrides, config, dataset, batch, bf16
        self.features, self.targets = load_batch(dataset, batch)
        self.model = PIEModel(config).train()
        self.optimiser = torch.optim.AdamW(self.model.parameters(), lr=self.config.lr,
                                           weight_decay=self.config.weight_decay)
        self.phases: Dict[str, List[float]] = {name: [] for name in self.PHASES}
        self.timers = [BlockTimer(self.model), BlockTimer(self.model.backbone, "backbone.")]
        self.timed_steps = 0

    def _autocast(self):
        import contextlib

        return torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()

    def step(self, record: bool) -> None:
        from pie_agent.loss import pie_loss

        if not record:
            for timer in self.timers:
                timer.totals.clear()
        t0 = time.perf_counter()
        with self._autocast():
            predictions = self.model(self.features)
            t1 = time.perf_counter()
            loss = pie_loss(self.targets, predictions, self.config, self.features)["loss"]
        t2 = time.perf_counter()
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        self.optimiser.step()
        t4 = time.perf_counter()
        if record:
            self.timed_steps += 1
            for name, (a, b) in zip(self.PHASES, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t0, t4))):
                self.phases[name].append((b - a) * 1e3)

    def report(self, top_ops: int = 15) -> Dict[str, Any]:
        """The timings so far, the ``top_ops`` operators of one profiled step (0: no profiled step; reading the
        profiler's trace costs seconds) and the data-loading cost."""
        from torch.profiler import ProfilerActivity, profile

        blocks = {name: total / max(1, self.timed_steps) for timer in self.timers
                  for name, total in timer.totals.items()}
        for timer in self.timers:
            timer.remove()
        ops = []
        if top_ops > 0:
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                self.step(record=False)
            ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:top_ops]
        return {
            "overrides": self.overrides, "bf16_autocast": self.bf16,
            "parameters": sum(p.numel() for p in self.model.parameters()),
            "input_shapes": {k: list(v.shape) for k, v in self.features.items()},
            "phases_ms_median": {name: round(statistics.median(v), 1) for name, v in self.phases.items()},
            "step_ms": [round(v, 1) for v in self.phases["step"]],
            "forward_blocks_ms": {name: round(ms, 1) for name, ms in sorted(blocks.items(), key=lambda kv: -kv[1])},
            "top_ops_self_cpu_ms": {op.key: round(op.self_cpu_time_total / 1e3, 1) for op in ops},
            "data_loading": time_loading(self.dataset, self.batch),
        }


def profile_recipes(recipes: Dict[str, Dict[str, Any]], world: Path, batch: int, warmup: int, steps: int,
                    work: Path, preset: str = "small", top_ops: int = 15) -> Dict[str, Dict[str, Any]]:
    """Every recipe ({name: {"overrides", "bf16"}}) stepped round-robin - A, B, C, A, B, C, ... - so that the
    machine's changing load (it moves a step by ~30 % here) falls on all of them alike; then each reported."""
    datasets: Dict[str, Any] = {}  # one cache per distinct overrides: a recipe's two precisions share it
    runs = {}
    for name, spec in recipes.items():
        config = getattr(PIEConfig, preset)(**spec["overrides"])
        key = json.dumps(spec["overrides"], sort_keys=True)
        if key not in datasets:
            datasets[key] = recipe_dataset(config, world, work / f"cache_{len(datasets)}")
        runs[name] = RecipeStep(spec["overrides"], config, datasets[key], batch, spec["bf16"])
    for index in tqdm(range(warmup + steps), desc="round-robin steps"):
        for run in runs.values():
            run.step(record=index >= warmup)
    return {name: run.report(top_ops) for name, run in runs.items()}


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=["small", "tiny", "paper"], default="small",
                        help="PIEConfig preset the overrides apply to (the learning bench trains small)")
    parser.add_argument("--config", action="append", default=[], metavar="FIELD=VALUE",
                        help="PIEConfig override of the preset (repeatable)")
    parser.add_argument("--perception-recipe", action="store_true",
                        help="add the learning bench's best perception recipe (sessions 27-31) before --config")
    parser.add_argument("--compare", action="store_true", help="also profile the plain preset, same world")
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: every core)")
    parser.add_argument("--image-size", default="320x180", help="camera WxH (the learning bench's default)")
    parser.add_argument("--precision", choices=["32-true", "bf16-mixed", "both"], default="32-true",
                        help="bf16-mixed: forward and loss under CPU bf16 autocast (what --pie-precision auto "
                             "picks where the CPU has bf16 kernels); both: each recipe twice")
    parser.add_argument("--top-ops", type=int, default=15,
                        help="operators listed from one torch.profiler step per recipe (0: skip that step)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name", default="recipe")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.top_ops < 0:
        raise ValueError(f"--top-ops must be >= 0, got {args.top_ops}")
    if args.batch > args.scenes:  # one sample per one-scene log: refuse before generating anything
        raise ValueError(f"--batch {args.batch} needs at least as many --scenes, got {args.scenes}")
    items = (PERCEPTION_RECIPE if args.perception_recipe else ()) + tuple(args.config)
    recipes = {args.name: parse_overrides(items)}
    if args.compare:
        recipes = {args.preset: {}, **recipes}
    precisions = {"32-true": [False], "bf16-mixed": [True], "both": [False, True]}[args.precision]
    runs = {f"{name}_bf16" if bf16 and args.precision == "both" else name: {"overrides": overrides, "bf16": bf16}
            for name, overrides in recipes.items() for bf16 in precisions}
    torch.set_num_threads(args.threads or len(os.sched_getaffinity(0)))
    torch.manual_seed(args.seed)
    report: Dict[str, Any] = {"preset": args.preset, "batch": args.batch, "warmup": args.warmup, "steps": args.steps,
                              "threads": torch.get_num_threads(), "image_size": args.image_size, "recipes": {}}
    with tempfile.TemporaryDirectory(prefix="pie_step_profile_") as tmp:
        world = make_world(Path(tmp) / "world", args.scenes, args.image_size, args.seed)
        report["recipes"] = profile_recipes(runs, world, args.batch, args.warmup, args.steps, Path(tmp) / "caches",
                                            args.preset, args.top_ops)
    for name, result in report["recipes"].items():
        phases = result["phases_ms_median"]
        print(f"{name}: step {phases['step']:.0f} ms (forward {phases['forward']:.0f}, loss {phases['loss']:.0f}, "
              f"backward {phases['backward']:.0f}, AdamW {phases['optimiser']:.0f}); loading a batch "
              f"{result['data_loading']['load_collate_ms_median']:.0f} ms")
        for block, ms in list(result["forward_blocks_ms"].items())[:8]:
            print(f"    forward {block:40s} {ms:8.1f} ms")
        for op, ms in list(result["top_ops_self_cpu_ms"].items())[:8]:
            print(f"    op {op:45s} {ms:8.1f} ms self CPU")
    report["machine"] = {"cpu_count": os.cpu_count(), "cpu_model": cpu_model(), "bf16_kernels": cpu_has_bf16_kernels(),
                         "platform": platform.platform(), "torch": torch.__version__,
                         "load_average_at_end": os.getloadavg()}
    out = Path(args.out) if args.out else RESULTS / f"training_step_profile_{args.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2), encoding="utf-8")
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main()
