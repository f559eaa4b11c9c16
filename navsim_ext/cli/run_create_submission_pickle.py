"""Run an agent on a split and write ``submission.pkl`` (NAVSIM's ``run_create_submission_pickle.py``).

    python -m navsim_ext.cli.run_create_submission_pickle agent=pie_agent train_test_split=navtest \
        team_name=T authors=A email=e@x institution=I country=C output_dir=/data/sub [submission_version=v1]

Privileged agents (``requires_scene=True``) are refused, as in NAVSIM. Tokens whose agent call raises are left
out (NAVSIM does the same) and listed in the log. The pickle holds ``navsim.common.dataclasses.Trajectory``
objects, so it loads where only the official navsim is installed (see navsim_ext.submission).
"""
from __future__ import annotations

import logging
import os
import traceback
from typing import Dict, List, Optional, Tuple

import hydra
from hydra.utils import instantiate
from omegaconf import DictConfig
from tqdm import tqdm

from navsim_ext.cli._scoring import build_split, container
from navsim_ext.evaluation.sources import _scene_loader
from navsim_ext.submission import build_submission, write_submission

logger = logging.getLogger(__name__)
CONFIG_PATH = "../configs/pdm_scoring"
CONFIG_NAME = "default_run_create_submission_pickle"


def compute_predictions(agent, scene_loader, show_progress: bool = True, tokens: Optional[List[str]] = None,
                        stage: str = "first", initialize: bool = True) -> Tuple[Dict[str, object], List[str]]:
    """{token: Trajectory} for ``tokens`` (default: the first-stage tokens of ``scene_loader``) and the failed ones."""
    if getattr(agent, "requires_scene", False):
        raise ValueError("In evaluation, no access to the annotated scene is provided, only to the AgentInput: "
                         f"agent {type(agent).__name__} has requires_scene=True and cannot make a submission")
    if initialize:
        agent.initialize()
    if tokens is None:
        tokens = list(getattr(scene_loader, "tokens_stage_one", scene_loader.tokens))
    predictions: Dict[str, object] = {}
    failed: List[str] = []
    for token in tqdm(tokens, desc=f"Running {stage} stage evaluation", disable=not show_progress):
        try:
            predictions[token] = agent.compute_trajectory(scene_loader.get_agent_input_from_token(token))
        except Exception:
            logger.warning("agent failed for token %s:\n%s", token, traceback.format_exc())
            failed.append(token)
    return predictions, failed


def run_create_submission_pickle(cfg: DictConfig) -> str:
    agent = instantiate(cfg.agent)
    if getattr(agent, "requires_scene", False):
        raise ValueError(f"agent {type(agent).__name__} has requires_scene=True: submissions need a sensor-only agent")
    split = build_split(cfg)
    loader = _scene_loader(split.navsim_log_path, split.original_sensor_path, split.filter_for(), agent.get_sensor_config())
    verbose = bool(cfg.get("verbose", True))
    predictions, failed = compute_predictions(agent, loader, verbose)
    second: Dict[str, object] = {}
    second_tokens = getattr(loader, "reactive_tokens_stage_two", None)  # navhard-style splits only
    if second_tokens and str(cfg.submission_version) == "v2":
        second, failed_two = compute_predictions(agent, loader, verbose, list(second_tokens), "second", False)
        failed += failed_two
    metadata = {k: cfg[k] for k in ("team_name", "authors", "email", "institution", "country")}
    submission = build_submission(predictions, second, container(metadata), version=str(cfg.submission_version))
    path = write_submission(os.path.join(str(cfg.output_dir), "submission.pkl"), submission)
    logger.info("submission with %d predictions (%d failed tokens) written to %s", len(predictions), len(failed), path)
    return path


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    run_create_submission_pickle(cfg)


if __name__ == "__main__":
    main()
