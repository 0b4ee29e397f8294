# PPO on CartPole-v1, tuned for training wall time on a CPU: CartPole's native vectorized env (8 copies in
# one numpy array) and the rl-baselines3-zoo hyperparameters (n_steps 32, one 256-sample minibatch, 20 epochs,
# gamma 0.98, lambda 0.8, lr 1e-3 and clip 0.2 both decayed linearly, tanh, vf_coef 0.5).
# vf_coef is 1.0 here because Canary's value loss is ½·mean((V − R)²) (CleanRL's convention) while SB3's, for
# which the zoo tuned 0.5, is mean((V − R)²) without the ½: 1.0 gives the same gradient. With the max grad norm
# of 0.5 shared by actor and critic the scale matters; with it and tanh, one update on the same batch from the
# same weights matches SB3's to 1e-7. ReLU (used before) makes a gradient step ~25% cheaper on this CPU but
# learned slower: eval return ~10 after 2k steps vs ~70 with tanh, and a median of 24.6k vs 14.3k steps to a
# 475 eval (5 seeds, evals every 2,048 steps).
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
  vf_coef: 1.0
  hidden_sizes: [64, 64]
  activation: tanh
eval: {every_steps: 5000, episodes: 10}
