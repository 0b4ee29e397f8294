# The fast-SAC study's final sweep (../shared/seeds, 001: "Num envs in {1024, 2048, 4096}, batch size in
# {1024, 2048, 4096, 8192}, update ratios 20/20/10, 20/5/10, 10/10/5, ...") on PickCube-v1 with ManiSkill's
# GPU backend, from configs/pickcube_sac_gpu.yaml, asked with 3 seeds a point and an interval on each answer.
#
# An update ratio Q/policy/target is three run-config fields: Q updates per iteration
# (sac.grad_steps_per_iteration), the policy every sac.policy_frequency Q updates, the targets every
# sac.target_network_frequency (2, from the base, in all of the study's ratios). Q {10, 20} x policy every
# {1, 4} gives 10/10/5, 10/2.5/5, 20/20/10 and 20/5/10. 3 x 4 x 2 x 2 = 48 points x 3 seeds = 144 runs.
#
# The study compares wall time, so the score is the training time (rollout + update, evaluation excluded)
# until the eval success rate first reaches 0.9, and successive halving cuts on training seconds: rungs at
# 120, 360 and 1,080 s; no point is cut at a rung until 4 points reached it (min_points' default).
# One point at a time: its 3 seeds on 3 workers (one GPU each, or sharing one GPU's memory).
#
#   canary sweep configs/sweep_pickcube_sac_gpu.yaml --wait
name: pickcube-sac-gpu
base: configs/pickcube_sac_gpu.yaml
parameters:
  env.num_envs: {values: [1024, 2048, 4096]}
  sac.batch_size: {values: [1024, 2048, 4096, 8192]}
  sac.grad_steps_per_iteration: {values: [10, 20]}
  sac.policy_frequency: {values: [1, 4]}
seeds: 3
metric: {name: eval/success_once, goal: maximize, score: time_to_threshold, threshold: 0.9, axis: train_time}
method: grid
max_parallel: 1
early_stop:
  collapse: trial              # a critical collapse alert stops that seed (with a final checkpoint)
  pruner: successive_halving
  resource: train_time         # seconds of rollout + update
  min_resource: 120
  reduction_factor: 3
