#!/usr/bin/env bash
# Runs every fuzz target (or the ones named after SECONDS) with libFuzzer for SECONDS each
# (default 60), one process at a time, and prints a table: executions, coverage (edges `cov`,
# features `ft`), corpus size, crashes. New inputs go to a scratch corpus
# ($LFD_FUZZ_WORK, default target/fuzz-work/TARGET), never into the committed
# corpus/TARGET, which is read as seeds. Crashes go to artifacts/TARGET/.
#
#   tests/fuzz/run.sh            # 60 s per target
#   tests/fuzz/run.sh 300 message dataset_file
#
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Not run by CI.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
secs="${1:-60}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cd "$here/fuzz_targets" && ls *.rs | sed 's/\.rs$//')
fi
work="${LFD_FUZZ_WORK:-$here/target/fuzz-work}"
logs="$work/logs"
mkdir -p "$logs"
cd "$here/../.."
# Build every target first (debug assertions on; overflow checks come from the profile).
for t in "${targets[@]}"; do
    cargo +nightly fuzz build --fuzz-dir tests/fuzz -a "$t"
done
rows=()
for t in "${targets[@]}"; do
    mkdir -p "$work/$t" "$here/artifacts/$t"
    before=$(ls "$here/artifacts/$t" | wc -l)
    set +e
    cargo +nightly fuzz run --fuzz-dir tests/fuzz -a "$t" "$work/$t" "$here/corpus/$t" -- \
        -max_total_time="$secs" -timeout=5 -rss_limit_mb=2048 -malloc_limit_mb=2048 \
        -print_final_stats=1 >"$logs/$t.log" 2>&1
    status=$?
    set -e
    after=$(ls "$here/artifacts/$t" | wc -l)
    execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$logs/$t.log" | tail -1 | awk '{print $2}')
    last=$(grep -E '^#[0-9]+' "$logs/$t.log" | tail -1)
    cov=$(sed -nE 's/.* cov: ([0-9]+).*/\1/p' <<<"$last")
    ft=$(sed -nE 's/.* ft: ([0-9]+).*/\1/p' <<<"$last")
    corp=$(sed -nE 's/.* corp: ([0-9]+)\/([0-9a-zA-Z]+).*/\1 (\2)/p' <<<"$last")
    rows+=("$(printf '%-24s %12s %7s %7s %16s %8s %6s' "$t" "${execs:-?}" "${cov:-?}" "${ft:-?}" \
        "${corp:-?}" "$((after - before))" "$status")")
done
printf '%-24s %12s %7s %7s %16s %8s %6s\n' target executions cov ft corpus crashes exit
printf '%s\n' "${rows[@]}"
echo "logs: $logs; crashes: $here/artifacts/TARGET/"
