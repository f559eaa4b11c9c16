"""CPU latency of the PIE network vs. our DiffusionDrive and Transfuser modes (same code, blocks switched off).

Forward: batch 1, eval, no_grad, ``--threads`` (2) intra-op threads, median (and min) of ``--repeats`` (10)
after ``--warmup`` (3) runs, the three models timed round-robin so outside load affects them alike. Training step: batch 2, forward + loss + backward + AdamW step, median of
``--train-repeats`` (3) after one warm-up. GMACs of one eval forward via ``torch.utils.flop_counter``
(counted FLOPs / 2; ops it does not model, e.g. grid_sample, are left out). Writes
``bench/results/model_latency.json``. Reference (issue #7): official DiffusionDrive 460 ms / 37.5 GMACs,
official Transfuser 364 ms / 27.4 GMACs on this kind of machine. Goal: PIE forward <= 1.15x our DiffusionDrive.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from typing import Dict, List, Optional

import torch
from tqdm import tqdm

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from pie_agent import PIEConfig, PIEModel  # noqa: E402
from pie_agent.loss import pie_loss  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "model_latency.json")


def random_batch(config: PIEConfig, batch: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    status = torch.zeros(batch, config.status_dim)
    status[:, 1] = 1.0  # straight
    status[:, 4:] = torch.randn(batch, config.status_dim - 4, generator=gen)
    features = {
        "camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width, generator=gen),
        "lidar_feature": torch.rand(batch, 1, config.lidar_resolution, config.lidar_resolution, generator=gen),
        "status_feature": status,
    }
    n = config.num_bounding_boxes
    targets = {
        "trajectory": torch.cumsum(torch.rand(batch, config.num_poses, 3, generator=gen), dim=1),
        "agent_states": torch.randn(batch, n, 5, generator=gen), "agent_labels": torch.rand(batch, n, generator=gen) > 0.7,
        "agent_velocities": torch.randn(batch, n, 2, generator=gen),
        "bev_semantic_map": torch.randint(0, config.num_bev_classes,
                                          (batch, config.bev_semantic_height, config.bev_semantic_width), generator=gen),
        "action_label": torch.ones(batch, dtype=torch.long),
    }
    return features, targets


def gmacs(model: PIEModel, features) -> Optional[float]:
    try:
        from torch.utils.flop_counter import FlopCounterMode  # torch >= 2.1
    except ImportError:
        return None
    counter = FlopCounterMode(display=False)
    # Counted with autograd on: FlopCounterMode's module tracker fails on no_grad inputs in some torch versions;
    # only the forward runs, so the count is the same.
    with counter:
        model(features)
    return counter.get_total_flops() / 2e9


def time_forwards(models: Dict[str, PIEModel], features: Dict[str, Dict], warmup: int,
                  repeats: int):
    """Round-robin timing (model A, B, C, A, B, C, ...) so load from other processes hits every model alike.
    Returns wall-clock and process CPU milliseconds (all threads) per run; on a loaded machine the CPU time
    is the steadier measure of the work a forward needs."""
    wall: Dict[str, List[float]] = {name: [] for name in models}
    cpu: Dict[str, List[float]] = {name: [] for name in models}
    with torch.no_grad():
        for model in models.values():
            model.eval()
        for index in tqdm(range(warmup + repeats), desc="forward rounds"):
            for name, model in models.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                model(features[name])
                if index >= warmup:
                    wall[name].append((time.perf_counter() - start) * 1e3)
                    cpu[name].append((time.process_time() - start_cpu) * 1e3)
    return wall, cpu


def time_train_step(model: PIEModel, config: PIEConfig, features, targets, repeats: int) -> List[float]:
    model.train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    samples = []
    for index in range(1 + repeats):
        start = time.perf_counter()
        loss = pie_loss(targets, model(features), config, features)["loss"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if index >= 1:
            samples.append((time.perf_counter() - start) * 1e3)
    return samples


def main(argv: Optional[List[str]] = None) -> Dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--train-repeats", type=int, default=3)
    parser.add_argument("--preset", choices=["paper", "small"], default="paper",
                        help="size of all three models (small = the CPU preset, for a quick look)")
    parser.add_argument("--output", default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    base = PIEConfig.paper() if args.preset == "paper" else PIEConfig.small()
    variants = {
        "pie": base,
        "diffusiondrive_mode": PIEConfig.diffusiondrive(**{k: v for k, v in base.to_dict().items() if k not in _SWITCHES}),
        "transfuser_mode": PIEConfig.transfuser(**{k: v for k, v in base.to_dict().items()
                                                   if k not in _SWITCHES + ("trajectory_weight", "bev_semantic_weight")}),
    }
    models = {name: PIEModel(config) for name, config in variants.items()}
    batches = {name: random_batch(config, 1)[0] for name, config in variants.items()}
    forward, forward_cpu = time_forwards(models, batches, args.warmup, args.repeats)
    results: Dict[str, Dict] = {}
    for name, config in tqdm(variants.items(), desc="train steps / GMACs"):
        model = models[name]
        train_features, train_targets = random_batch(config, 2, seed=1)
        train = time_train_step(model, config, train_features, train_targets, args.train_repeats)
        model.zero_grad(set_to_none=True)
        results[name] = {
            "parameters": sum(p.numel() for p in model.parameters()),
            "forward_ms_median": statistics.median(forward[name]), "forward_ms_min": min(forward[name]),
            "forward_ms": forward[name], "forward_cpu_ms_median": statistics.median(forward_cpu[name]),
            "forward_cpu_ms": forward_cpu[name],
            "train_step_ms_median": statistics.median(train), "train_step_ms": train,
            "gmacs": gmacs(model.eval(), batches[name]),
        }
        tqdm.write(f"{name:22s} {results[name]['parameters'] / 1e6:6.2f}M  forward median "
                   f"{results[name]['forward_ms_median']:8.1f} ms (min {results[name]['forward_ms_min']:.1f}, CPU "
                   f"{results[name]['forward_cpu_ms_median']:.1f})  "
                   f"train step (B=2) {results[name]['train_step_ms_median']:8.1f} ms  GMACs {results[name]['gmacs']}")
    ratio = results["pie"]["forward_ms_median"] / results["diffusiondrive_mode"]["forward_ms_median"]
    ratio_min = results["pie"]["forward_ms_min"] / results["diffusiondrive_mode"]["forward_ms_min"]
    ratio_cpu = results["pie"]["forward_cpu_ms_median"] / results["diffusiondrive_mode"]["forward_cpu_ms_median"]
    report = {
        "preset": args.preset, "threads": args.threads, "warmup": args.warmup, "repeats": args.repeats,
        "train_batch": 2, "forward_batch": 1, "models": results,
        "pie_over_diffusiondrive_forward": ratio, "pie_over_diffusiondrive_forward_min": ratio_min,
        "pie_over_diffusiondrive_forward_cpu_time": ratio_cpu,
        "goal_pie_over_diffusiondrive": 1.15, "goal_met": ratio <= 1.15,
        "load_average_at_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "reference_official": {"diffusiondrive": {"forward_ms": 460, "gmacs": 37.5},
                               "transfuser": {"forward_ms": 364, "gmacs": 27.4}},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "torch": torch.__version__,
                    "python": platform.python_version()},
    }
    print(f"PIE / DiffusionDrive-mode forward: wall median {ratio:.3f}, wall min {ratio_min:.3f}, "
          f"CPU time {ratio_cpu:.3f} (goal <= 1.15)")
    os.makedirs(os.path.dirname(args.output), exist_ok=True)
    with open(args.output, "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=2)
    print(f"wrote {args.output}")
    return report


_SWITCHES = ("use_bdm", "use_red", "use_velocity_head", "use_ami", "use_anchor_selection", "diffusion_head")

if __name__ == "__main__":
    main()
