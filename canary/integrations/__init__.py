"""Adapters that send metrics from the training libraries people already use to a Canary run.

`canary.integrations.sb3.CanaryCallback` for Stable-Baselines3, `canary.integrations.tensorboard.SummaryWriter`
for scripts written against TensorBoard's writer (CleanRL and most research code). Each imports its library
only when used, so `canary` itself stays light.
"""
