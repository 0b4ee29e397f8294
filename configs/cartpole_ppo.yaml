# PPO on CartPole-v1, tuned for training wall time on a CPU (time/rollout_time + time/update_time until a
# deterministic 10-episode eval return >= 475, evals every 5,000 env steps, 1 torch thread).
# On this CPU a gradient step costs ~2-3 ms almost regardless of its batch size (per-op overhead, not
# arithmetic), and CartPole's native vectorized env makes env steps nearly free, so the fastest setting is the
# one with the FEWEST gradient steps that still learns in few env steps. The rl-baselines3-zoo settings
# (8 envs x 32 steps, one 256-sample minibatch, 20 epochs, lr 1e-3, gamma 0.98, lambda 0.8) take 80 gradient
# steps per 1,024 env steps; here 16 envs x 32 steps give one 512-sample minibatch, 4 epochs (8 gradient steps
# per 1,024 env steps), with a 5x higher lr (5e-3, annealed with the clip range as the zoo does) and a longer
# credit horizon (gamma 0.99, lambda 0.95).
# Swept (3-5 seeds each, CPU seconds to solve): envs 8-64 x steps 16-64; epochs 3-20; 1-2 minibatches;
# lr 1e-3-7e-3, annealed or not; gamma/lambda 0.98/0.8, 0.99/0.9, 0.99/0.95; tanh vs relu. Batches of
# 1-2k samples with <= 8 gradient steps and lr <= 2e-3 mostly failed to solve in 1e5 steps; relu learned slower;
# gamma 0.99 / lambda 0.95 solved in fewer steps than 0.98/0.8 at every lr tried. This setting solved all 10
# seeds tried (median 22.5k env steps, 10k-45k; the zoo settings here: 25k-40k), at ~0.9-1.4 s of CPU.
# vf_coef is 1.0 because Canary's value loss is ½·mean((V − R)²) while SB3's, for which the zoo tuned 0.5, has
# no ½: 1.0 gives the same gradient (with the zoo settings one update then matches SB3's to 1e-7).
algo: ppo
env: {id: CartPole-v1, num_envs: 16}
total_timesteps: 100000
seed: 1
ppo:
  num_steps: 32
  learning_rate: 0.005
  anneal_lr: true
  anneal_clip: true   # the clip range decays with the lr (the zoo's clip lin_0.2)
  gamma: 0.99
  gae_lambda: 0.95
  num_minibatches: 1
  update_epochs: 4
  ent_coef: 0.0
  vf_coef: 1.0
  hidden_sizes: [64, 64]
  activation: tanh
eval: {every_steps: 5000, episodes: 10}
