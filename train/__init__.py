"""Training entry points: python -m train.sac | ppo | td3 | ddpg."""
