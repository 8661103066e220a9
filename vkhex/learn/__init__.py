"""vkhex.learn: training and what reads its results (JAX, Flax, Brax, Orbax).

agents/              SAC / TD3 / DDPG: one off-policy trainer, data-parallel over devices
ppo.py               PPO through Brax's trainer
offpolicy_runner.py  the SAC / TD3 / DDPG backend of experiment.run
experiment.py        flags, run directory, logging, resume (imports no backend)
cli.py               python -m train.<algo>: picks the backend, calls experiment.run
checkpoint.py        Orbax checkpoints of a run (state and policy items)
policy.py            load_policy(run_dir): the deterministic policy of a checkpoint
export.py            the deploy bundle (.npz) and the ONNX policy for vkhex.deploy
"""
