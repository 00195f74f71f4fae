#!/usr/bin/env bash
# Remake every committed study report from its committed runs (docs/results/<study>/runs):
# results.md, runs.csv and the figures. Run it after a change to the report, in the ctrlz
# environment: `bash scripts/with_env.sh bash scripts/reports.sh [study ...]`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "${root}"
py="${PYTHON:-.venv/bin/python}"
# study name -> extra report arguments (the studies cut at a budget read (a)'s runs)
declare -A from=([threshold_cut_200k]=threshold [threshold_cut_300k]=threshold
                [threshold_sync_cut_500k]=threshold_sync)
declare -A cut=([threshold_cut_200k]=200000 [threshold_cut_300k]=300000
               [threshold_sync_cut_500k]=500000)
# the studies judged with Holm's correction over all their supervised cells (their
# pre-registration names that family)
declare -A family=([collapse]=1)
studies=("$@")
if [ ${#studies[@]} -eq 0 ]; then
  studies=(ablation ablation_cap ablation_cap_sync threshold threshold_cut_200k threshold_cut_300k
           threshold_sync threshold_sync_cut_500k threshold_rec high_lr high_lr_rolling
           high_lr_sync randomized randomized_rec collapse dev_reinforce dev_ddpg)
fi
for study in "${studies[@]}"; do
  src="docs/results/${from[$study]:-$study}/runs"
  if [ ! -d "${src}" ]; then
    echo "reports: ${study}: no committed runs in ${src}, skipped"
    continue
  fi
  args=()
  if [ -n "${cut[$study]:-}" ]; then args=(--until-step "${cut[$study]}"); fi
  if [ -n "${family[$study]:-}" ]; then args+=(--holm-family); fi
  "${py}" -m experiments report "${src}" --out "docs/results/${study}" "${args[@]}"
done
