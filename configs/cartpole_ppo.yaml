# PPO on CartPole-v1, tuned for training wall time on a CPU: CartPole's native vectorized env (8 copies in
# one numpy array), the rl-baselines3-zoo schedule (n_steps 32, one 256-sample minibatch, 20 epochs,
# gamma 0.98, lambda 0.8, linearly annealed lr 1e-3), and ReLU instead of tanh: on this CPU tanh and its
# backward were most of a 64x64 update's cost, and ReLU solves in as few steps.
# Tried and slower in seconds (3 seeds, eval every 5k or 2k steps): 16 envs x 32 (steady at 2k-step evals,
# but at 5k-step evals one seed needed 60k steps), 32 envs x 16 or 32, 10-15 epochs, lr 1.5e-3-3e-3,
# vf_coef 1. Solves (eval return 475+ at 5k-step evals) in about 10-25k steps.
algo: ppo
env: {id: CartPole-v1, num_envs: 8}
total_timesteps: 100000
seed: 1
ppo:
  num_steps: 32
  learning_rate: 0.001
  anneal_lr: true
  anneal_clip: true   # the zoo decays the clip range with the lr (clip lin_0.2)
  gamma: 0.98
  gae_lambda: 0.8
  num_minibatches: 1
  update_epochs: 20
  ent_coef: 0.0
  hidden_sizes: [64, 64]
  activation: relu
eval: {every_steps: 5000, episodes: 10}
