# PPO on CartPole-v1, tuned for training wall time on a CPU: CartPole's native vectorized env (8 copies in
# one numpy array), the rl-baselines3-zoo hyperparameters (n_steps 32, one 256-sample minibatch, 20 epochs,
# gamma 0.98, lambda 0.8, linearly annealed lr 1e-3). Solves (eval return 475+) in about 20-35k steps.
algo: ppo
env: {id: CartPole-v1, num_envs: 8}
total_timesteps: 100000
seed: 1
ppo:
  num_steps: 32
  learning_rate: 0.001
  anneal_lr: true
  gamma: 0.98
  gae_lambda: 0.8
  num_minibatches: 1
  update_epochs: 20
  ent_coef: 0.0
  hidden_sizes: [64, 64]
eval: {every_steps: 5000, episodes: 10}
