#!/usr/bin/env bash
# Run a command inside the ctrlz environment (venv, ament index, localhost-only DDS,
# a ROS domain of its own). Used by the Makefile and CI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=../setup.bash
source "${root}/setup.bash"
exec "$@"
