"""Evaluation scripts: reproduction of the paper's figures and controller checks."""
