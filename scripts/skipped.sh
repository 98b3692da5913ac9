#!/usr/bin/env bash
# The checks `cargo test` skipped on this machine (tests/it/common: `skip` adds a line each to the file $1), and
# their count: printed after the run by `make test`, so that a skip is in the summary and not only on a captured
# stream. Exits 0: a skip is reported, not failed.
file=${1:?usage: scripts/skipped.sh target/tmp/skipped.txt}
if [ -s "$file" ]; then
    echo "cargo test: $(wc -l < "$file") checks skipped on this machine:"
    cat "$file"
else
    echo "cargo test: 0 checks skipped"
fi
