"""Is the dense vehicle head under-trained, or does the BEV feature lack the vehicles? A probe on a trained PIE.

The dense head finds ~55 % of the validation vehicles, as few as on the training logs, and a wider, deeper trunk
trained jointly did not find more (docs/learning_bench.md, "Which vehicles the dense head misses"). This script
freezes a learning-bench checkpoint, keeps the BEV feature its dense head reads (a forward hook: the (B, C, h, w)
input of ``model.dense_agent_head``) for the training logs and the validation logs of the training run's own split,
and trains dense heads on those fixed features alone for ``--epochs`` epochs (AdamW, cosine lr; seconds per epoch,
where a joint PIE step takes ~1.7 s): the checkpoint's own head, continued, and a fresh head of the same shape.
Recall and precision on the validation logs, and on as many training samples, after each epoch
(:class:`pie_agent.diagnostics.AgentDetection`, 2 m).
If the heads climb well above the joint run's recall, the feature holds the vehicles and the joint training is too
short for the head; if they stay, the backbone has to learn them.

    python bench/dense_head_probe.py --work /work/learn25 --epochs 20 --out bench/results/dense_head_probe.json
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def bev_features(model, dataset, batch_size: int = 16, desc: str = "BEV features"):
    """(N, C, h, w) float32 inputs of ``model.dense_agent_head`` over ``dataset`` in order, and the targets the
    dense loss reads (``agent_states``, ``agent_labels``, ``agent_velocities``) stacked."""
    import torch
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    captured: List[torch.Tensor] = []
    hook = model.dense_agent_head.register_forward_hook(lambda module, inputs, output: captured.append(
        inputs[0].detach().float().cpu()))
    targets: Dict[str, List[torch.Tensor]] = {"agent_states": [], "agent_labels": [], "agent_velocities": []}
    try:
        with torch.no_grad():
            for features, target in tqdm(DataLoader(dataset, batch_size=batch_size), desc=desc, unit="batch"):
                model(features)
                for key in targets:
                    targets[key].append(target[key])
    finally:
        hook.remove()
    return torch.cat(captured), {key: torch.cat(value) for key, value in targets.items()}


def evaluate(head, features, targets, batch_size: int = 64) -> Dict[str, Any]:
    """:class:`pie_agent.diagnostics.AgentDetection` of ``head`` on fixed (N, C, h, w) ``features``."""
    import torch

    from pie_agent.diagnostics import AgentDetection

    metric = AgentDetection(prefix="dense_")
    head.eval()
    with torch.no_grad():
        for start in range(0, len(features), batch_size):
            part = slice(start, start + batch_size)
            metric.update(head(features[part]), {key: value[part] for key, value in targets.items()})
    return metric.result()


def train_head(head, train, val, epochs: int, lr: float, bev_radius: float, seed: int,
               batch_size: int = 16) -> List[Dict[str, Any]]:
    """AdamW (weight decay 0.01) on :func:`pie_agent.model.dense_agent_head.dense_agent_loss` over the fixed
    ``train`` features, cosine lr from ``lr``; after every epoch (epoch 0: before) the validation detection and the
    recall / precision on as many training samples (``train_recall``, ``train_precision``: does it fit what it sees?)."""
    import torch

    from pie_agent.model.dense_agent_head import dense_agent_loss

    features, targets = train
    every = max(1, len(features) // len(val[0]))  # as many training samples as validation ones, spread over the logs
    seen = (features[::every][:len(val[0])], {k: v[::every][:len(val[0])] for k, v in targets.items()})

    def measured(epoch: int, **extra) -> Dict[str, Any]:
        on_train = evaluate(head, *seen)
        return {"epoch": epoch, **extra, **evaluate(head, *val),
                "train_recall": on_train["recall"], "train_precision": on_train["precision"]}

    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.01)
    steps = epochs * math.ceil(len(features) / batch_size)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda i: 0.5 * (1 + math.cos(math.pi * i / steps)))
    history = [measured(0)]
    for epoch in range(1, epochs + 1):
        head.train()
        started, total = time.perf_counter(), 0.0
        for batch in torch.randperm(len(features), generator=generator).split(batch_size):
            loss = dense_agent_loss(head(features[batch]), {k: v[batch] for k, v in targets.items()}, bev_radius)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(batch)
        history.append(measured(epoch, train_loss=round(total / len(features), 4),
                                seconds=round(time.perf_counter() - started, 1)))
        print(f"epoch {epoch:3d}  loss {history[-1]['train_loss']:7.3f}  val recall {history[-1]['recall']}  "
              f"precision {history[-1]['precision']}  training-sample recall {history[-1]['train_recall']}",
              flush=True)
    return history


def trained_run(work: Path, checkpoint: Optional[str], train_samples: int = 0, need_dense_head: bool = False):
    """(checkpoint, the trained PIE model in eval mode, training-log and validation-log datasets of its feature
    cache, split as its training split them) of a learning-bench folder; ``train_samples`` > 0 keeps only the first
    that many training samples (a ``Subset``)."""
    import torch

    from bench.candidate_scorer_variants import default_checkpoint
    from navsim_ext.training.dataset import CacheOnlyDataset
    from navsim_ext.training.log_split import split_log_names
    from pie_agent.agent import PIEAgent, stored_config
    from pie_agent.pipeline import TRAINED
    from pie_agent.pipeline_train import VAL_LOG_FRACTION

    checkpoint = checkpoint or default_checkpoint(work)
    config = stored_config(checkpoint)
    if need_dense_head and not (config or {}).get("dense_agent_head"):
        raise SystemExit(f"{checkpoint}: no stored config with dense_agent_head=true - nothing to probe")
    if not config:
        raise SystemExit(f"{checkpoint}: no stored PIE config - is this a learning-bench checkpoint?")
    cache = work / "runs" / f"cache_{TRAINED['pie']}"
    if not cache.is_dir():
        raise SystemExit(f"{cache}: no PIE feature cache in this work folder")
    agent = PIEAgent(config={**config, "anchor_path": str(work / "runs" / "anchors.npz")}, checkpoint_path=checkpoint,
                     require_map=False)
    agent.initialize()
    builders = (agent.get_feature_builders(), agent.get_target_builders())
    train_logs, val_logs = split_log_names(CacheOnlyDataset(cache, *builders, show_progress=False).log_names,
                                           val_fraction=VAL_LOG_FRACTION)  # the split training used
    train_data = CacheOnlyDataset(cache, *builders, show_progress=False, log_names=train_logs)
    if train_samples:
        train_data = torch.utils.data.Subset(train_data, range(min(train_samples, len(train_data))))
    return checkpoint, agent.model.eval(), train_data, CacheOnlyDataset(cache, *builders, show_progress=False,
                                                                        log_names=val_logs)


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder with a dense_agent_head PIE")
    parser.add_argument("--checkpoint", default=None, help="default: the folder's last.ckpt")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--train-samples", type=int, default=0, help="only this many training samples (0: all)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "dense_head_probe.json"))
    args = parser.parse_args(argv)
    if args.epochs < 1 or args.lr <= 0 or args.train_samples < 0:
        raise SystemExit(f"--epochs {args.epochs} must be >= 1, --lr {args.lr} > 0, --train-samples >= 0")
    import torch

    from pie_agent.model.dense_agent_head import DenseAgentHead

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    work = Path(args.work)
    checkpoint, model, train_data, val_data = trained_run(work, args.checkpoint, args.train_samples,
                                                          need_dense_head=True)
    train = bev_features(model, train_data, desc="BEV features (training logs)")
    val = bev_features(model, val_data, desc="BEV features (validation logs)")
    c = model.config
    fresh = DenseAgentHead(c.bev_features_channels, c.bev_radius, c.num_bounding_boxes,
                           hidden_channels=c.dense_head_channels, convs=c.dense_head_convs)
    heads = {"trained_head_continued": copy.deepcopy(model.dense_agent_head), "fresh_head": fresh}
    result = {"benchmark": "dense_head_probe", "machine": {"python": platform.python_version(),
                                                          "processor": platform.processor(),
                                                          "torch_threads": args.threads},
              "work": str(work), "checkpoint": checkpoint, "epochs": args.epochs, "lr": args.lr,
              "train_samples": len(train[0]), "val_samples": len(val[0]), "feature_shape": list(train[0].shape[1:]),
              "joint_run_val": evaluate(model.dense_agent_head, *val), "heads": {}}
    for name, head in heads.items():
        print(f"-- {name}", flush=True)
        result["heads"][name] = train_head(head, train, val, args.epochs, args.lr, c.bev_radius, args.seed)
        Path(args.out).write_text(json.dumps(result, indent=1))  # a finished head is never lost
    best = {name: max(h["recall"] or 0.0 for h in history) for name, history in result["heads"].items()}
    print(f"joint run recall {result['joint_run_val']['recall']}  best probe recall {best}  -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
