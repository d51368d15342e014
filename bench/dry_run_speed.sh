#!/usr/bin/env bash
# A --fast dry-run beside a real-time one of the same paper profile (optimal
# descent, tf = 0.6 orbits, default camera, everything recorded): prints each
# run's rig time and wall time and the ratio. Needs a release build:
#   cargo build --release --workspace && bench/dry_run_speed.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/tetherlab
out=$(mktemp -d)
"$bin" plan --model rig --direction descent --tf-orbits 0.6 --out "$out/profile.csv" > /dev/null
for mode in fast real-time; do
  flag=""; [ "$mode" = fast ] && flag="--fast"
  start=$(date +%s.%N)
  "$bin" dry-run --profile "$out/profile.csv" $flag --runs-dir "$out/runs" --name "$mode" > "$out/$mode.txt"
  end=$(date +%s.%N)
  dir=$(sed -n 's/^run directory: //p' "$out/$mode.txt")
  python3 - "$dir/summary.json" "$mode" "$start" "$end" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
t = s["timing"]
cmd = float(sys.argv[4]) - float(sys.argv[3])
print(f"{sys.argv[2]:>9}: rig {t['rig_time_s']:.1f} s, experiment wall {t['wall_time_s']:.2f} s "
      f"({t['speedup']:.2f}x real time), whole command {cmd:.2f} s ({t['rig_time_s']/cmd:.2f}x), "
      f"jitter p99 {t['streaming_jitter_ms'][1]:.2f} ms, camera-to-estimate p50 {t['camera_to_estimate_ms'][0]:.1f} ms")
PY
done
rm -rf "$out"
