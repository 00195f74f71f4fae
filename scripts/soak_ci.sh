#!/usr/bin/env bash
# Soak the CI: clone this repository's HEAD fresh K times and run `CI=true bash .ci/run` in each
# clone, with a CPU hog beside it (HOG busy processes, 2 by default: a loaded two-core machine),
# and print pass/fail and the wall time of every run, then a summary line.
#
#   bash scripts/soak_ci.sh [K] [HOG]      # K = 5, HOG = 2 by default; HOG = 0: no hog
#
# Each clone builds its virtual environment from nothing (pip's cache makes that minutes, not
# tens of minutes). Logs stay in $SOAK_DIR (default /tmp/ctrlz-soak): run-<k>.log. The hog and
# every CI run are stopped by PID on any way out.
set -uo pipefail
k_runs="${1:-5}"
hogs="${2:-2}"
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dir="${SOAK_DIR:-/tmp/ctrlz-soak}"
mkdir -p "${dir}"
hog_pids=()
ci_pid=''

cleanup() {
  [ -n "${ci_pid}" ] && kill -TERM -- "-${ci_pid}" 2>/dev/null
  for pid in "${hog_pids[@]}"; do kill "${pid}" 2>/dev/null; done
}
trap cleanup EXIT
trap 'exit 130' INT TERM

for ((h = 0; h < hogs; h++)); do
  # a busy loop in its own process: the load a second job puts on the cores
  ( while :; do :; done ) &
  hog_pids+=("$!")
done

passed=0
failed=0
for ((k = 1; k <= k_runs; k++)); do
  clone="${dir}/clone-${k}"
  rm -rf "${clone}"
  git clone -q "${repo}" "${clone}"
  start=$(date +%s)
  # a process group of its own, so that cleanup stops the whole CI run
  setsid env CI=true bash "${clone}/.ci/run" > "${dir}/run-${k}.log" 2>&1 < /dev/null &
  ci_pid=$!
  wait "${ci_pid}"
  rc=$?
  ci_pid=''
  wall=$(( $(date +%s) - start ))
  summary="$(grep -E '^=+ .*(passed|failed).* in ' "${dir}/run-${k}.log" | tail -1)"
  if [ "${rc}" -eq 0 ]; then
    passed=$((passed + 1)); verdict=PASS
  else
    failed=$((failed + 1)); verdict=FAIL
  fi
  printf 'run %d of %d: %s (rc %d) in %dm%02ds, hog %d: %s\n' "${k}" "${k_runs}" "${verdict}" \
    "${rc}" $((wall / 60)) $((wall % 60)) "${hogs}" "${summary:-no pytest summary}"
  rm -rf "${clone}"
done
echo "soak: ${passed} of ${k_runs} green, ${failed} failed (logs in ${dir})"
[ "${failed}" -eq 0 ]
