"""vkhex.viz: pictures of rollouts.

render.py      MuJoCo offscreen rendering of qpos trajectories to video
phase_plot.py  support / swing phase diagrams (paper Figs. 9-10)
"""
