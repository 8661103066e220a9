"""vkhex: adaptive hexapod gaits with RL on a hierarchical controller, in JAX + MuJoCo MJX."""

__version__ = "0.1.0"
