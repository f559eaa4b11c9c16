# Log replay of the human driver (NAVSIM's `agent=human_agent`); privileged: requires_scene=True, so it is
# scored with compute_trajectory(agent_input, scene) and refused by the submission script.
_target_: navsim_ext.agents.human_agent.HumanAgent
_convert_: 'all'

trajectory_sampling:
  _target_: navsim_ext.compat.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
