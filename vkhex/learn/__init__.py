"""vkhex.learn."""
