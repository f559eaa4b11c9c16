"""Score a submission pickle against metric caches (NAVSIM's ``run_pdm_score_from_submission.py``).

    python -m navsim_ext.cli.run_pdm_score_from_submission submission_file_path=/path/submission.pkl \
        metric_cache_path=/data/metric_cache train_test_split=navtest output_dir=/data/exp/sub

Only ``navsim_ext`` is needed (no navsim / nuplan): the pickle is read by a restricted unpickler. The first-stage
predictions are scored with one-stage semantics (v2 EPDMS, or ``version=v1`` PDMS); second-stage predictions are
counted in ``summary.json`` but not scored (the reactive two-stage simulation is not implemented).
"""
from __future__ import annotations

import logging
import os

import hydra
from omegaconf import DictConfig

from navsim_ext.cli._scoring import build_backend, build_split, evaluation_kwargs, log_result
from navsim_ext.evaluation import EvaluationResult, SubmissionSource, run_evaluation

logger = logging.getLogger(__name__)
CONFIG_PATH = "../configs/pdm_scoring"
CONFIG_NAME = "default_run_pdm_score_from_submission"


def run_pdm_score_from_submission(cfg: DictConfig) -> EvaluationResult:
    use_split = str(cfg.get("use_split", "auto")).lower()
    split = None
    if use_split in ("true", "auto"):
        if os.path.isdir(str(cfg.navsim_log_path)):
            split = build_split(cfg)
        elif use_split == "true":
            raise FileNotFoundError(f"use_split=true but navsim_log_path {cfg.navsim_log_path} does not exist")
        else:
            logger.info("no logs at %s: scoring the submission's own tokens", cfg.navsim_log_path)
    source = SubmissionSource(str(cfg.submission_file_path))
    result = run_evaluation(source, split=split, backend=build_backend(cfg), **evaluation_kwargs(cfg))
    log_result(result)
    return result


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    run_pdm_score_from_submission(cfg)


if __name__ == "__main__":
    main()
