#!/usr/bin/env bash
# The accuracy numbers of the README's "How good", reproduced (about 50 minutes on
# 2 cores). Every number comes from `gaitcast evaluate` on takes the model never
# trained on, with the baselines in the same run. Output: JSON files in $OUT.
#   benchmarks/accuracy_protocols.sh [OUT_DIR]      (run from the project root)
set -euo pipefail
B=${GAITCAST_DATA:-../shared/data}/bandai-namco-2/bvh
OUT=${1:-accuracy-results}
G=${GAITCAST:-.venv/bin/gaitcast}
PY=${PYTHON:-.venv/bin/python}
LABEL='dataset-2_([a-z-]+)_'
mkdir -p "$OUT"
validation() {  # the validation takes a model records in its provenance
    "$PY" -c "import sys; from gaitcast.models.hmm import HierarchicalModel as H
print(' '.join('$B/' + e['file'] for e in H.load(sys.argv[1]).meta['provenance']['validation_files']))" "$1"
}
# (a) held out by take: the bundled default model on its own validation takes.
"$G" evaluate --model default --bvh $(validation models/bundled/default.gcm) --label "$LABEL" --json > "$OUT/a.json"
"$G" evaluate --model default --bvh $(validation models/bundled/default.gcm) --label "$LABEL" --json --no-baselines --noise high --misalign 10 > "$OUT/a_noise.json"
# (b) held out by style: train on four styles, test on two (youthful, the third, chose the runtime's defaults).
"$G" train --bvh $(ls "$B"/*.bvh | grep -E '_(active|exhausted|feminine|normal)_') -o "$OUT/style.gcm" --json > "$OUT/style_train.json"
"$G" evaluate --model "$OUT/style.gcm" --bvh $(ls "$B"/*.bvh | grep -E '_(elderly|masculine)_') --label "$LABEL" --json > "$OUT/b.json"
"$G" evaluate --model "$OUT/style.gcm" --bvh $(ls "$B"/*.bvh | grep -E '_(elderly|masculine)_') --label "$LABEL" --json --no-baselines --noise high --misalign 10 > "$OUT/b_noise.json"
# Oracle lookups on the same takes (gaitcast.models.oracle): what knowing part of the true motion gives.
"$PY" benchmarks/oracle_lookups.py --model default --bvh $(validation models/bundled/default.gcm) --label "$LABEL" --json > "$OUT/oracle_a.json"
"$PY" benchmarks/oracle_lookups.py --model "$OUT/style.gcm" --bvh $(ls "$B"/*.bvh | grep -E '_(elderly|masculine)_') --label "$LABEL" --json > "$OUT/oracle_b.json"
# Confidence on behaviours a model never saw, against held-out takes of those it knows.
for held in _run_ walk-turn; do
    name=${held//[-_]/}
    "$G" train --bvh $(ls "$B"/*.bvh | grep -v -- "$held") -o "$OUT/no$name.gcm" --json > "$OUT/no${name}_train.json"
    "$G" evaluate --model "$OUT/no$name.gcm" --bvh $(ls "$B"/*.bvh | grep -- "$held" | awk 'NR % 4 == 1') --label "$LABEL" --json --no-baselines > "$OUT/no${name}_unseen.json"
    "$G" evaluate --model "$OUT/no$name.gcm" --bvh $(validation "$OUT/no$name.gcm") --label "$LABEL" --json --no-baselines > "$OUT/no${name}_known.json"
done
echo "wrote $OUT/"
