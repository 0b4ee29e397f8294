# PickCube-v1 on ManiSkill's CPU backend (one env per process): the GPU recipe scaled down to a few cores.
# 8 envs, batch 1,024, 4 Q updates per iteration (targets every 2nd), smaller networks; same gamma 0.8,
# observation normalization and fixed 50-step episodes. Expect hours, not minutes, to a high success rate.
algo: sac
env:
  id: PickCube-v1
  num_envs: 8
  sim_backend: cpu
  max_episode_steps: 50
  ignore_terminations: true
  kwargs: {control_mode: pd_joint_delta_pos}
total_timesteps: 500000
seed: 1
device: cpu
sac:
  batch_size: 1024
  buffer_size: 200000
  learning_starts: 4000
  gamma: 0.8
  tau: 0.05
  policy_lr: 5.0e-4
  q_lr: 5.0e-4
  alpha_lr: 5.0e-3
  hidden_sizes: [256, 256]
  q_layer_norm: true
  obs_normalization: true
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 4
  policy_frequency: 1
  target_network_frequency: 2
  bootstrap_at_done: always
log_every_steps: 2000
eval: {every_steps: 20000, episodes: 16, num_envs: 8}
