# PDM-Closed rule-based planner (NAVSIM tables' "PDM-Closed"), privileged: requires_scene=True, so it is
# scored with compute_trajectory(agent_input, scene) and refused by run_create_submission_pickle. Needs the
# scene's vector map (NUPLAN_MAPS_ROOT). See docs/evaluation.md.
_target_: navsim_ext.agents.pdm_closed_agent.PDMClosedAgent
_convert_: 'all'

trajectory_sampling:
  _target_: navsim_ext.compat.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
