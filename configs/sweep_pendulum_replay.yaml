# The replay study's question (../shared/seeds, 004: "Experience Replay Methods in Soft Actor-Critic") at CPU
# scale, asked properly: which batch size, buffer size and replay kind SAC wants, with 3 seeds per setting
# (the study ran one per setting "for resource constraints") and an interval on every answer.
#
# SAC on Pendulum-v1 for 20,000 env steps (configs/pendulum_sac.yaml). The study's buffers run from 50,000 to
# 1,000,000 transitions over about 1,000,000 updates, 5% to 100% of a run; here the same fractions of a
# 20,000-step run are 1,000 and 20,000, with 5,000 (a quarter) between. 3 × 3 × 2 = 18 points × 3 seeds.
#
#   canary sweep configs/sweep_pendulum_replay.yaml --wait
name: pendulum-replay
base: configs/pendulum_sac.yaml
parameters:
  sac.batch_size: {values: [64, 256, 512]}
  sac.buffer_size: {values: [1000, 5000, 20000]}
  sac.replay.kind: {values: [uniform, prioritized]}
seeds: 3
metric: {name: eval/return, goal: maximize, score: final}
method: grid
max_parallel: 2
early_stop:
  collapse: trial              # a critical collapse alert stops that seed (with a final checkpoint)
  pruner: successive_halving   # a point whose seeds' mean falls behind at a rung is stopped there
  resource: env_steps
  min_resource: 5000           # rungs at 5,000 and 10,000 env steps (evaluations come every 1,000)
  reduction_factor: 2
