# PPO on ManiSkill PickCube-v1 (state obs) with ManiSkill's tuned GPU settings (examples/baselines/ppo):
# 4096 envs on the GPU backend, 4-step rollouts, 32 minibatches, 8 epochs, gamma 0.8, lambda 0.9,
# target KL 0.1, 3x256 tanh MLPs; evaluation on 16 envs with fixed-length episodes.
algo: ppo
env: {id: PickCube-v1, num_envs: 4096, sim_backend: gpu}
total_timesteps: 8000000
seed: 1
device: cuda
ppo:
  num_steps: 4
  learning_rate: 0.0003
  gamma: 0.8
  gae_lambda: 0.9
  num_minibatches: 32
  update_epochs: 8
  clip_coef: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 0.1
  hidden_sizes: [256, 256, 256]
  activation: tanh
eval: {every_steps: 409600, episodes: 16, num_envs: 16}
