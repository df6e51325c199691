#!/usr/bin/env bash
# run-tests.sh BIN... - run each Criterion test binary with a time limit and
# print one closing line over all of them: "tests: N passed, N failed", and
# each binary's wall time.
# A binary that crashes or times out counts as one failure of its own.
set -u
passed=0 failed=0 bad=()
limit=${BT_TEST_TIMEOUT:-900}
for t in "$@"; do
    echo "== $t"
    out=$(mktemp)
    t0=$SECONDS
    timeout -k 10 "$limit" "$t" --jobs 2 2>&1 | tee "$out"
    rc=${PIPESTATUS[0]}
    echo "== $t: $((SECONDS - t0)) s"
    line=$(grep -a 'Synthesis:' "$out" | tail -n 1)
    p=$(sed -n 's/.*Passing: \([0-9]*\).*/\1/p' <<<"$line")
    f=$(sed -n 's/.*Failing: \([0-9]*\).*/\1/p' <<<"$line")
    c=$(sed -n 's/.*Crashing: \([0-9]*\).*/\1/p' <<<"$line")
    rm -f "$out"
    passed=$((passed + ${p:-0}))
    failed=$((failed + ${f:-0} + ${c:-0}))
    if [ "$rc" -ne 0 ]; then
        bad+=("$t (exit $rc)")
        [ -z "$line" ] && failed=$((failed + 1))
    fi
done
echo
for b in "${bad[@]+"${bad[@]}"}"; do echo "FAILED: $b"; done
echo "tests: $passed passed, $failed failed"
[ "$failed" -eq 0 ] && [ ${#bad[@]} -eq 0 ]
