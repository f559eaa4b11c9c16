"""Hydra configs of run_pdm_score, run_pdm_score_from_submission and run_create_submission_pickle."""
