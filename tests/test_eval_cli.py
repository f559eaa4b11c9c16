"""The Hydra CLIs compose from navsim_ext/configs and run end to end: cache -> score -> submission -> score."""
from __future__ import annotations

import json
import os

import pytest
from hydra import compose, initialize_config_module

from _eval_helpers import world_fixture
from navsim_ext.cli.run_create_submission_pickle import run_create_submission_pickle
from navsim_ext.cli.run_metric_caching import run_metric_caching
from navsim_ext.cli.run_pdm_score import run_pdm_score
from navsim_ext.cli.run_pdm_score_from_submission import run_pdm_score_from_submission


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    yield from world_fixture(tmp_path_factory)


def _cfg(module, name, overrides):
    with initialize_config_module(config_module=module, version_base=None):
        return compose(config_name=name, overrides=overrides)


def test_cli_chain(world, tmp_path):
    log = sorted(world["tokens_per_log"])[0]
    common = ["train_test_split=synthetic", f"navsim_log_path={world['split'].navsim_log_path}",
              f"train_test_split.scene_filter.log_names=[{log}]", "verbose=false"]
    cache = str(tmp_path / "metric_cache")
    caching = run_metric_caching(_cfg("navsim_ext.configs.metric_caching", "default_metric_caching",
                                      common + [f"metric_cache_path={cache}", "worker=sequential"]))
    assert caching["built"] == 15 and caching["failed"] == {}
    scoring = common + [f"metric_cache_path={cache}", "worker=sequential"]
    scored = run_pdm_score(_cfg("navsim_ext.configs.pdm_scoring", "default_run_pdm_score",
                                scoring + [f"output_dir={tmp_path / 'cv'}", "agent=constant_velocity_agent"]))
    assert scored.summary["num_valid"] == 15
    sub_dir = str(tmp_path / "sub")
    path = run_create_submission_pickle(_cfg(
        "navsim_ext.configs.pdm_scoring", "default_run_create_submission_pickle",
        common + [f"output_dir={sub_dir}", "team_name=t", "authors=a", "email=e", "institution=i", "country=c"]))
    assert path == os.path.join(sub_dir, "submission.pkl")
    from_sub = run_pdm_score_from_submission(_cfg(
        "navsim_ext.configs.pdm_scoring", "default_run_pdm_score_from_submission",
        scoring + [f"output_dir={tmp_path / 'from_sub'}", f"submission_file_path={path}"]))
    assert from_sub.summary["score"] == scored.summary["score"]
    with open(from_sub.summary_path) as handle:
        assert json.load(handle)["source"]["kind"] == "submission"
    with pytest.raises(Exception, match="requires_scene"):
        run_create_submission_pickle(_cfg(
            "navsim_ext.configs.pdm_scoring", "default_run_create_submission_pickle",
            common + [f"output_dir={sub_dir}", "agent=pdm_closed_agent", "team_name=t", "authors=a", "email=e",
                      "institution=i", "country=c"]))
