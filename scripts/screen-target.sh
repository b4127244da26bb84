#!/usr/bin/env bash
# Screening of BiCQL-ML's reward target (issue 13, lever 1) by the reward audit (session 9): the paper's
# inverse Bellman target, the soft advantage, and the soft advantage with 4 alternatives, through
# scripts/screen-variants.sh (which says what is written where).
#   scripts/screen-target.sh OUT [TASK...]        (default tasks: walker2d halfcheetah hopper ant; 10 trajectories)
set -euo pipefail
out=${1:?usage: scripts/screen-target.sh OUT [TASK...]}
shift
exec "$(dirname "$0")/screen-variants.sh" "$out" \
  'inverse-bellman={}' \
  'soft-advantage={"reward_target": "soft_advantage"}' \
  'soft-advantage-alt4={"reward_target": "soft_advantage", "reward_alternatives": 4}' \
  -- "$@"
