"""vkhex.viz."""
