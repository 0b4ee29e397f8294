# PPO on Pendulum-v1 after the rl-baselines3-zoo settings (4 envs, n_steps 1024, gamma 0.9, lambda 0.95,
# 10 epochs, lr 1e-3), with observation normalization in place of the zoo's gSDE.
algo: ppo
env: {id: Pendulum-v1, num_envs: 4}
total_timesteps: 100000
seed: 1
ppo:
  num_steps: 1024
  learning_rate: 0.001
  gamma: 0.9
  gae_lambda: 0.95
  num_minibatches: 64
  update_epochs: 10
  clip_coef: 0.2
  obs_normalization: true
eval: {every_steps: 10000, episodes: 10}
