#!/usr/bin/env bash
# Set up the project's virtual environment in .venv (idempotent), then run a task:
#   scripts/dev.sh demo [ocra demo options]   retarget the built-in demo motion
#   scripts/dev.sh test [pytest options]      run the test suite
# Re-installs only when pyproject.toml, setup.py, this script or the native kernel's C sources
# (ocra_torch/native/csrc, compiled by the install) change.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=.venv
PY=${PYTHON:-python3}
# The CPU wheel of torch (pip takes it from this machine's disk). A plain `torch` would
# pull a CUDA build of several GB; elsewhere set OCRA_TORCH to the torch you want.
TORCH_SPEC=${OCRA_TORCH:-torch==2.13.0}
# camera, ros2 and ros2-test: MediaPipe and real rclpy for the tracker and ROS 2 node tests (in one
# venv: the ROS wheels' re-exec hook adds about 20 ms to each Python start, measured).
EXTRAS=${OCRA_EXTRAS:-dev,parity,viz,ros,cluster,camera,ros2,ros2-test}

want="$(cat pyproject.toml setup.py scripts/dev.sh ocra_torch/native/csrc/* | sha256sum | cut -d' ' -f1) $TORCH_SPEC $EXTRAS"
stamp="$VENV/.ocra-setup"
if [ ! -x "$VENV/bin/python" ]; then
  echo "creating $VENV" >&2
  "$PY" -m venv "$VENV"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "installing $TORCH_SPEC and ocra-torch[$EXTRAS] into $VENV" >&2
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "$TORCH_SPEC"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e ".[$EXTRAS]"
  echo "$want" > "$stamp"
fi

task=${1:-}
[ $# -gt 0 ] && shift
case "$task" in
  demo) exec "$VENV/bin/ocra" demo "$@" ;;
  test) exec "$VENV/bin/python" -m pytest -q "$@" ;;
  *) echo "usage: scripts/dev.sh demo|test [options]" >&2; exit 2 ;;
esac
