# PickCube-v1 PPO scaled down for the CPU backend (one env per process): 4 envs, 50-step rollouts (one episode),
# otherwise ManiSkill's tuned settings. Expect a few hundred env steps/s per core: a smoke-scale run.
algo: ppo
env: {id: PickCube-v1, num_envs: 4, sim_backend: cpu}
total_timesteps: 200000
seed: 1
device: cpu
ppo:
  num_steps: 50
  learning_rate: 0.0003
  gamma: 0.8
  gae_lambda: 0.9
  num_minibatches: 4
  update_epochs: 8
  target_kl: 0.1
  hidden_sizes: [256, 256, 256]
  activation: tanh
eval: {every_steps: 20000, episodes: 4, num_envs: 2}
