"""Canary's RL engine: SAC and PPO trainers, replay buffers, env factory, evaluation and run config."""
