#!/usr/bin/env bash
# The figures a refactor must leave unchanged, for one build: `reproduce --rig sim`
# (Table 1's terminal angles and residuals), a real-time dry-run on the firmware in
# QEMU, and an open-loop and a closed-loop dry-run of a mismatched rig (the closed
# loop's test setup). Run it for two trees side by side and compare the lines:
#   bench/behaviour.sh [REPO]        (default: this repository; needs its release build
#                                     and scripts/build-qemu-firmware)
set -euo pipefail
repo=$(cd "${1:-$(dirname "$0")/..}" && pwd)
bin=$repo/target/release/tetherlab
tmp=$(mktemp -d)
trap '[ -n "${KEEP:-}" ] || rm -rf "$tmp"' EXIT
cd "$repo"
summary() {
  python3 - "$1" "$2" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); t = s.get("timing") or {}; m = s.get("mcu_link") or {}
f = lambda v, k=1e3: "-" if v is None else f"{v * k:.2f}"
tr = (s.get("truth") or {}).get("rms_filtered_rad") or [None, None]
c = s.get("closed_loop")
print(f"{sys.argv[2]:12} {s['status']:9} th(tf) {f(s['theta_tf_rad'][0])} {f(s['theta_tf_rad'][1])} mrad"
      f"  residual {f(s['residual_amplitude_rad'][0])} {f(s['residual_amplitude_rad'][1])} mrad"
      f"  camera-truth rms {f(tr[0])} {f(tr[1])} mrad  jitter p99 {f(t.get('streaming_jitter_ms', [None]*3)[1], 1)} ms"
      f"  host silence max {f(m.get('longest_host_silence_awake_ms'), 1)} ms"
      + (f"  re-plans {c['accepted']}/{c['replans']}" if c else ""))
PY
}
echo "== reproduce --rig sim"
"$bin" reproduce --rig sim --out "$tmp/reproduce" > "$tmp/reproduce.txt" 2>&1
cat "$tmp/reproduce/table1_rig.csv"
sed -e 's/observe_orbits = 2.0/observe_orbits = 0.5/' \
    -e "s#calibration = \"paper-camera.toml\"#calibration = \"$repo/calibration/paper-camera.toml\"#" \
    calibration/paper-rig.toml > "$tmp/rig.toml"
"$bin" plan --model rig --direction descent --tf-orbits 0.6 --terminal all --out "$tmp/descent.csv" > /dev/null
printf 'model = "rig"\ndamping_ratio = 0.0394\nphi_deg = 12.5\nm1_kg = 0.099\nm2_kg = 0.081\n' > "$tmp/truth.toml"
run() {
  local name=$1; shift
  "$bin" dry-run --config "$tmp/rig.toml" --profile "$tmp/descent.csv" --runs-dir "$tmp/runs" --name "$name" "$@" \
    > "$tmp/$name.txt" 2>&1 || true
  summary "$(sed -n 's/^run directory: //p' "$tmp/$name.txt")/summary.json" "$name"
}
echo "== dry-runs (real time)"
run qemu --mcu qemu
mis=(--sim-params "$tmp/truth.toml" --sim-release-theta1-rad 0.03 --sim-release-theta2-rad -0.03)
run open-loop "${mis[@]}"
run closed-loop "${mis[@]}" --closed-loop
