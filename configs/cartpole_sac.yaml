# Discrete SAC (Christodoulou 2019) on CartPole-v1: exact expectations over the two actions in the critic
# target, actor and alpha losses. Target entropy = 0.7 * log 2: with |A| = 2 the paper's 0.98 keeps alpha
# growing, and 0.7-0.8 is what works on CartPole.
algo: sac
env: {id: CartPole-v1, num_envs: 4}
total_timesteps: 30000
seed: 1
device: cpu
torch_threads: 1
sac:
  batch_size: 256
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  tau: 0.01
  policy_lr: 3.0e-4
  q_lr: 1.0e-3
  hidden_sizes: [64, 64]
  target_entropy_scale: 0.7
  steps_per_env_per_iteration: 1
  grad_steps_per_iteration: 2
  policy_frequency: 1
  target_network_frequency: 1
  bootstrap_at_done: truncated
eval: {every_steps: 5000, episodes: 10}
