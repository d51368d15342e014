#!/usr/bin/env bash
# identify's time on 2 and on 10 dry-runs, two builds side by side (issue 22):
#   [RUNS="2 10"] bench/identify.sh BEFORE_BIN AFTER_BIN [WORKDIR]
# The runs: 4.8 s optimal transits (0.8 orbits), descent and ascent in turn, of
# a rig with phi = 12.35 deg, zeta = 0.0118 and release angles drawn per run,
# made once with AFTER_BIN's dry-run --fast. Each identify is one process,
# timed whole (wall and CPU), then its estimates are printed side by side.
set -euo pipefail
before=$1 after=$2 work=${3:-$(mktemp -d)}
mkdir -p "$work"
cat >"$work/rig.toml" <<'TOML'
model = "rig"
phi_deg = 12.35
damping_ratio = 0.0118
TOML
for d in descent ascent; do
  [ -f "$work/$d.csv" ] || "$after" plan --model rig --direction "$d" --tf-orbits 0.8 --terminal all --out "$work/$d.csv" >/dev/null
done
release=("-0.03 0.02" "0.02 -0.035" "0.035 0.01" "-0.01 -0.03" "0.025 0.025"
         "-0.035 -0.01" "0.015 -0.02" "-0.02 0.035" "0.03 -0.015" "-0.025 0.03")
dirs=()
for k in $(seq 0 9); do
  d=$([ $((k % 2)) = 0 ] && echo descent || echo ascent)
  set -- ${release[$k]}
  existing=$(ls -d "$work"/runs/*-run$k 2>/dev/null | head -1 || true)
  if [ -z "$existing" ]; then
    "$after" dry-run --fast --profile "$work/$d.csv" --runs-dir "$work/runs" --name "run$k" \
      --sim-params "$work/rig.toml" --sim-release-theta1-rad "$1" --sim-release-theta2-rad "$2" >/dev/null
    existing=$(ls -d "$work"/runs/*-run$k | head -1)
  fi
  dirs+=("$existing")
done
for n in ${RUNS:-2 10}; do
  for which in ${WHICH:-before after}; do
    bin=$([ $which = before ] && echo "$before" || echo "$after")
    out="$work/fit-$which-$n"
    /usr/bin/time -f "%e %U %S" -o "$work/time" "$bin" identify "${dirs[@]:0:$n}" --out "$out" >"$out.txt" 2>&1
    read -r wall user sys <"$work/time"
    printf '%-6s %2d runs: %7.1f s wall, %7.1f s CPU | %s\n' "$which" "$n" "$wall" "$(echo "$user + $sys" | bc)" "$(head -1 "$out.txt")"
  done
done
