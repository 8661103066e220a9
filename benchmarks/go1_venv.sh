#!/usr/bin/env bash
# A venv for `python -m benchmarks.env_throughput --go1`: this interpreter's packages (the
# project's pins: jax, brax, mujoco, MJX) plus MuJoCo Playground 0.2.0; prints its python.
#
# Playground goes in without its dependencies (they are the project's, except warp-lang,
# which the MJX-JAX Go1 does not need, and lxml / tqdm, added here). Go1's visual meshes
# come from the MuJoCo Menagerie repository, which the wheel does not ship: the <mesh>
# lines are stripped from Go1's XMLs (visual geoms only, contype = conaffinity = 0, so
# the physics is unchanged) and the menagerie folder is stubbed.
set -euo pipefail
V=${1:-${GO1_VENV:-/tmp/vkhex-go1-venv}}
PY=${PYTHON:-python3}
if [ ! -f "$V/.ok" ]; then
  rm -rf "$V"
  "$PY" -m venv --system-site-packages "$V" >&2
  "$V/bin/pip" install -q --no-deps playground==0.2.0 lxml tqdm >&2
  SP=$("$V/bin/python" -c "import mujoco_playground, os; print(os.path.dirname(mujoco_playground.__file__))" | tail -n 1)  # MJX prints a warp notice on stdout
  sed -i '/<mesh /d; /mesh="/d' "$SP"/_src/locomotion/go1/xmls/*.xml
  mkdir -p "$SP"/external_deps/mujoco_menagerie/unitree_go1/assets
  touch "$V/.ok"
fi
echo "$V/bin/python"
