#!/usr/bin/env bash
# Several benchmarks/run_dclaw_gpu.sh modes in one GPU device call, packed for the trip back. A device call
# returns at most 8 files of $OUT and drops the rest, and $OUT starts empty at every call; so each mode writes
# under SCRATCH/<mode> (default /tmp/advjax_gpu, which a warm machine keeps between calls) and is packed into
# $OUT/<i>-<mode>.tgz as soon as it ends, so a call cut short still returns the modes it finished.
#   OUT=dir bash benchmarks/device_call.sh contacts recipe ttt     # at most 8 modes
# The environment is run_dclaw_gpu.sh's (TRAIN_LIMIT, WAVES, BEST_OF, ...). Each archive holds the mode's
# files, its stdout.log (which starts with the card's name) and the mode's exit status.
set -u -o pipefail
OUT=${OUT:?set OUT to the directory that comes back}
SCRATCH=${SCRATCH:-/tmp/advjax_gpu}
here=$(cd "$(dirname "$0")" && pwd)
if [ $# -eq 0 ] || [ $# -gt 8 ]; then
  echo "usage: OUT=dir bash benchmarks/device_call.sh MODE [MODE ...] (1 to 8 modes of run_dclaw_gpu.sh)" >&2
  exit 2
fi
mkdir -p "$OUT" "$SCRATCH"
i=0
for mode in "$@"; do
  i=$((i + 1))
  dir="$SCRATCH/$mode"
  mkdir -p "$dir"
  OUT="$dir" bash "$here/run_dclaw_gpu.sh" "$mode" > "$dir/stdout.log" 2>&1
  echo "mode $mode: exit status $?" >> "$dir/stdout.log"
  tar czf "$OUT/$i-$mode.tgz" -C "$SCRATCH" "$mode"
  tail -3 "$dir/stdout.log"
done
