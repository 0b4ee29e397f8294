# PushCube-v1 with the fast-SAC study's default GPU settings: 1,024 envs, batch 4,096, 20/20/10 update
# ratios (20 Q updates per iteration, actor every update, targets every 2nd), LayerNorm critics, gamma 0.8,
# fixed 50-step episodes with no bootstrap cut.
algo: sac
env:
  id: PushCube-v1
  num_envs: 1024
  sim_backend: gpu
  max_episode_steps: 50
  ignore_terminations: true
  kwargs: {control_mode: pd_joint_delta_pos}
total_timesteps: 1000000
seed: 1
device: cuda
sac:
  batch_size: 4096
  buffer_size: 1000000
  buffer_device: cuda
  learning_starts: 32768      # num_envs x 32
  gamma: 0.8
  tau: 0.005
  policy_lr: 3.0e-4
  q_lr: 3.0e-4
  alpha_lr: 3.0e-4
  hidden_sizes: [256, 256, 256]
  num_q: 2
  min_q: 2
  q_layer_norm: true
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 20
  policy_frequency: 1
  target_network_frequency: 2
  bootstrap_at_done: always
log_every_steps: 102400       # num_envs x horizon x 2
eval: {every_steps: 204800, episodes: 16, num_envs: 16}
