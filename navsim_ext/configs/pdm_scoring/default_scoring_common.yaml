# Keys shared by run_pdm_score and run_pdm_score_from_submission (navsim_ext/evaluation, docs/evaluation.md).
version: v2                   # v2: one-stage EPDMS (NAVSIM run_pdm_score_one_stage.py); v1: PDMS (NAVSIM v1.1)
traffic_agents: non_reactive  # log replay, NAVSIM's one-stage default (the only policy implemented)
worker: process               # process (pool, default) | sequential (this process) | ray
max_number_of_workers: null   # processes / Ray CPUs; null = all cores
start_method: spawn           # multiprocessing start method of the process pool
ray_address: null             # worker=ray: join this cluster (e.g. "auto" or "ray://host:10001"); null = local
max_tokens_per_task: null     # split a log into tasks of at most this many tokens (null = one task per log)
resume: true                  # continue the journal in output_dir; false starts over
verbose: true                 # progress bar and the breakdown table
scorer: {}                    # PDMScorerConfig field overrides, e.g. +scorer.human_penalty_filter=false
