#!/usr/bin/env bash
# Soak run (not part of CI): lockstep peg-in-hole episodes without end (`lfd run peg-in-hole
# --episodes 0`) for MINUTES (default 10), with every service's resident memory (VmRSS) sampled
# every 12 s and its health followed; at the end a table of memory (start, 1 min, end, growth
# per minute), message counts, episodes, and the messages lost in lockstep computed from the
# counters. Uses the learned policy when ~/.cache/lfd/pipeline holds it (no learning stage is
# started here), else --policy expert. See deploy/DEPLOY.md, "Soak run".
#
#   cargo build --release --workspace --bins
#   deploy/soak.sh          # 10 minutes
#   deploy/soak.sh 60       # an hour
#
# LFD_BIN_DIR: the binaries (default target/release); SOAK_OUT: the output directory (default a
# new /tmp/lfd-soak.*: run.log, samples.csv, logs/); SOAK_POLICY: force a controller
# (`expert`, `im+cs+oc`, ...); SOAK_SAMPLE_SECS: the sampling period.
set -euo pipefail
MINUTES=${1:-10}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN=${LFD_BIN_DIR:-$ROOT/target/release}
for b in lfd lfd-sim lfd-vision lfd-expert lfd-policy; do
    [[ -x $BIN/$b ]] || { echo "soak: $BIN/$b is missing: cargo build --release --workspace --bins" >&2; exit 1; }
done
PY=$(bash "$ROOT/deploy/python-env.sh")
OUT=${SOAK_OUT:-$(mktemp -d /tmp/lfd-soak.XXXXXX)}
args=(--minutes "$MINUTES" --bin-dir "$BIN" --out "$OUT" --sample-secs "${SOAK_SAMPLE_SECS:-12}")
[[ -n ${SOAK_POLICY:-} ]] && args+=(--policy "$SOAK_POLICY")
exec "$PY" "$ROOT/deploy/soak.py" "${args[@]}"
