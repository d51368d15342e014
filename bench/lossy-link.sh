#!/bin/sh
# The pty link under 1 % byte corruption and 1 % frame loss each way, beside
# two busy loops: prints, for each run, the least motion the reel's queue held
# ahead of the MCU's clock (the margin a link stall has before an underrun).
# Usage: bench/lossy-link.sh [RUNS]   (default 4: the test alone, then the
# whole binary once, 12 tests on 2 cores, which is how CI meets it).
set -eu
cd "$(dirname "$0")/.."
runs=${1:-4}
bin=$(cargo test --release -p hil-sim --test pty --no-run --message-format=json 2>/dev/null |
    sed -n 's/.*"executable":"\([^"]*pty-[^"]*\)".*/\1/p' | tail -1)
sh -c 'while :; do :; done' >/dev/null 2>&1 &
hog1=$!
sh -c 'while :; do :; done' >/dev/null 2>&1 &
hog2=$!
trap 'kill $hog1 $hog2 2>/dev/null || true' EXIT
for _ in $(seq "$runs"); do
    "$bin" lossy --nocapture 2>&1 | grep -E "lossy link|panicked|streams through" || true
done
"$bin" --nocapture 2>&1 | grep -E "lossy link|panicked|streams through" || true
