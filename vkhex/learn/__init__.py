"""vkhex.learn: training and what reads its results (JAX, Flax, Brax, Orbax).

agents/              SAC / TD3 / DDPG: one off-policy trainer, data-parallel over devices
ppo.py               PPO through Brax's trainer
offpolicy_runner.py  the SAC / TD3 / DDPG backend of experiment.run
experiment.py        flags, run directory, logging, resume (imports no backend)
cli.py               python -m train.<algo>: picks the backend, calls experiment.run
validate.py          every flag and config key checked before any compile or write
rundir.py            run-directory ownership (lock), fresh / resume / overwrite rules
interrupt.py         Ctrl-C: stop at the next checkpoint, exit 130
progress.py          the live progress display (compiling stage, ETA after compile)
compiles.py          what JAX compiles now (jax.monitoring): the progress line, start-up logs
checkpoint.py        Orbax checkpoints of a run (state and policy items, SHA-256, finite)
policy.py            load_policy(run_dir): the deterministic policy of a checkpoint
export.py            the deploy bundle (.npz) and the ONNX policy for vkhex.deploy
"""
