"""vkhex.sim."""
