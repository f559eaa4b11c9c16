# Constant-velocity baseline (NAVSIM's `agent=constant_velocity_agent`).
# `navsim_ext.compat.TrajectorySampling` is nuPlan's TrajectorySampling when nuplan is installed and ours
# otherwise, so this file works unchanged inside a NAVSIM install and standalone.
_target_: navsim_ext.agents.constant_velocity_agent.ConstantVelocityAgent
_convert_: 'all'

trajectory_sampling:
  _target_: navsim_ext.compat.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
