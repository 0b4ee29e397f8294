# SAC on MuJoCo HalfCheetah-v5 (CPU): the usual 2x256 networks and 1M steps, with the fast-SAC study's
# habits scaled to a few CPU envs: 8 envs, 4 updates per 8 env steps (UTD 0.5), batch 512, LayerNorm critics.
algo: sac
env: {id: HalfCheetah-v5, num_envs: 8}
total_timesteps: 1000000
seed: 1
device: auto
sac:
  batch_size: 512
  buffer_size: 1000000
  learning_starts: 10000
  gamma: 0.99
  tau: 0.005
  policy_lr: 3.0e-4
  q_lr: 1.0e-3
  hidden_sizes: [256, 256]
  q_layer_norm: true
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 4
  policy_frequency: 1
  target_network_frequency: 1
  bootstrap_at_done: truncated
eval: {every_steps: 20000, episodes: 10}
