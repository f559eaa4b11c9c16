"""Score an agent (or a trajectories file) over a split: NAVSIM's ``run_pdm_score_one_stage.py`` / v1 ``run_pdm_score.py``.

    python -m navsim_ext.cli.run_pdm_score agent=constant_velocity_agent train_test_split=synthetic \
        metric_cache_path=/data/metric_cache output_dir=/data/exp/cv            # v2 one-stage EPDMS
    ... version=v1 metric_cache_path=/data/metric_cache_v1                      # v1 PDMS
    ... trajectories_file=/data/plans.npz                                       # score a file instead
    ... worker=ray ray_address=auto                                             # on a Ray cluster

Writes ``<output_dir>/<timestamp>.csv`` (NAVSIM's columns and summary row), ``summary.json`` and the resume
journal ``results_journal.jsonl``; prints the per-sub-score table. Failed tokens become ``valid=False`` rows.
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig

from navsim_ext.cli._scoring import build_backend, build_split, container, evaluation_kwargs, log_result
from navsim_ext.evaluation import AgentSource, EvaluationResult, TrajectoryFileSource, run_evaluation

CONFIG_PATH = "../configs/pdm_scoring"  # relative: what Hydra 1.2 (stock NAVSIM) resolves
CONFIG_NAME = "default_run_pdm_score"


def run_pdm_score(cfg: DictConfig) -> EvaluationResult:
    split = build_split(cfg)
    if cfg.get("trajectories_file"):
        source = TrajectoryFileSource(str(cfg.trajectories_file))
    else:
        source = AgentSource(container(cfg.agent), split)
    result = run_evaluation(source, split=split, backend=build_backend(cfg), **evaluation_kwargs(cfg))
    log_result(result)
    return result


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    run_pdm_score(cfg)


if __name__ == "__main__":
    main()
