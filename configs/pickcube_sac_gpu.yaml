# The fast-SAC study's PickCube-v1 settings (ManiSkill GPU backend, state observations): 1,024 envs, batch
# 4,096, 10/10/5 update ratios per iteration (10 Q updates, actor every update, targets every 2nd),
# LayerNorm critics, gamma 0.8, observation normalization, fixed 50-step episodes with no bootstrap cut.
algo: sac
env:
  id: PickCube-v1
  num_envs: 1024
  sim_backend: gpu
  max_episode_steps: 50
  ignore_terminations: true
  kwargs: {control_mode: pd_joint_delta_pos}
total_timesteps: 2000000
seed: 1
device: cuda
sac:
  batch_size: 4096
  buffer_size: 1048576     # 1,024 steps per env: 20 episodes of 50
  buffer_device: cuda
  learning_starts: 131072     # num_envs x 128
  gamma: 0.8
  tau: 0.05
  policy_lr: 5.0e-4
  q_lr: 5.0e-4
  alpha_lr: 5.0e-3
  hidden_sizes: [256, 256, 256]
  num_q: 2
  min_q: 2
  q_layer_norm: true
  obs_normalization: true
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 10
  policy_frequency: 1
  target_network_frequency: 2
  bootstrap_at_done: always
log_every_steps: 51200        # num_envs x horizon
eval: {every_steps: 51200, episodes: 16, num_envs: 16}
