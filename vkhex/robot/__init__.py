"""vkhex.robot."""
