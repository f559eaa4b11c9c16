# Ego-status MLP baseline (NAVSIM's `agent=ego_status_mlp_agent`): velocity, acceleration and driving
# command -> future poses. See constant_velocity_agent.yaml for why TrajectorySampling goes through compat.
_target_: navsim_ext.agents.ego_status_mlp_agent.EgoStatusMLPAgent
_convert_: 'all'

trajectory_sampling:
  _target_: navsim_ext.compat.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
checkpoint_path: null   # Lightning checkpoint (or plain state dict) loaded by initialize()
hidden_layer_dim: 512
lr: 1e-4
