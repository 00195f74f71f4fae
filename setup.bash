# Source me: `source setup.bash` (bash or zsh) after `make venv` / `make test`.
# Puts the repo's virtual environment first on PATH, makes its ament index visible
# (so `ros2 run`-style lookups find ctrlz_ros, agent_node and ctrlz_msgs_py), and keeps
# DDS discovery on this machine.
_ctrlz_root="$(cd "$(dirname "${BASH_SOURCE[0]:-${(%):-%x}}")" && pwd)"
export VIRTUAL_ENV="${_ctrlz_root}/.venv"
if [ ! -x "${VIRTUAL_ENV}/bin/python" ]; then
  echo "ctrlz: ${VIRTUAL_ENV} is missing; run 'make venv' first" >&2
else
  case ":${PATH}:" in *":${VIRTUAL_ENV}/bin:"*) ;; *) export PATH="${VIRTUAL_ENV}/bin:${PATH}" ;; esac
  case ":${AMENT_PREFIX_PATH:-}:" in
    *":${VIRTUAL_ENV}:"*) ;;
    *) export AMENT_PREFIX_PATH="${VIRTUAL_ENV}${AMENT_PREFIX_PATH:+:${AMENT_PREFIX_PATH}}" ;;
  esac
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  # A domain of our own unless the user chose one: concurrent runs must not see each other.
  export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}"
fi
unset _ctrlz_root
