"""vkhex.sim: the MJX simulation (JAX).

env.py         VkHexEnv, the one env class (a Brax Env) and default_config(): the
               vkhex.robot stack inside mjx.step, eq. 15 reward, §3.5 terminations
rewards.py     the reward terms, each logged as reward/<name>
randomize.py   paper Table 3 domain randomization (Brax randomization_fn form)
rollout.py     batched evaluation rollouts, speed sweeps, summaries (behind eval/)
"""
