# PPO on HalfCheetah-v5 with CleanRL's MuJoCo settings (ppo_continuous_action.py): 2048-step rollouts,
# 32 minibatches, 10 epochs, annealed lr 3e-4, value clipping, observation and reward normalization.
algo: ppo
env: {id: HalfCheetah-v5, num_envs: 1}
total_timesteps: 1000000
seed: 1
ppo:
  num_steps: 2048
  learning_rate: 0.0003
  anneal_lr: true
  gamma: 0.99
  gae_lambda: 0.95
  num_minibatches: 32
  update_epochs: 10
  clip_coef: 0.2
  clip_vloss: true
  obs_normalization: true
  reward_normalization: true
eval: {every_steps: 50000, episodes: 10}
