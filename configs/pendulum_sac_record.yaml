# SAC on Pendulum-v1 as in pendulum_sac.yaml, with its evaluation episodes recorded: each evaluation writes a
# Rerun .rrd (frames, actions, rewards, observations) to the run's artifacts, opened from the Run page.
# Frames need Gymnasium's classic-control renderer (pygame, installed by `make install`).
algo: sac
env: {id: Pendulum-v1, num_envs: 8, kwargs: {render_mode: rgb_array}}
total_timesteps: 20000
seed: 1
device: cpu
torch_threads: 1
sac:
  batch_size: 512
  buffer_size: 100000
  learning_starts: 500
  gamma: 0.99
  tau: 0.01
  policy_lr: 1.0e-3
  q_lr: 1.0e-3
  hidden_sizes: [64, 64]
  num_q: 2
  min_q: 2
  q_layer_norm: true
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 2
  policy_frequency: 1
  target_network_frequency: 1
  bootstrap_at_done: truncated
# An evaluation every 5,000 steps: four recordings over the run, the last of the trained policy.
eval: {every_steps: 5000, episodes: 10, record: true}
