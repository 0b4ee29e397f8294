# SAC on Pendulum-v1, tuned for training wall time on a CPU (one torch thread), not for sample efficiency:
# several envs, a low update-to-data ratio (2 updates per 8 env steps), a larger batch, small networks.
# bench/bench_sac.py compares it with SB3 SAC (rl-baselines3-zoo settings) on the same machine.
algo: sac
env: {id: Pendulum-v1, num_envs: 8}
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
eval: {every_steps: 1000, episodes: 10}
