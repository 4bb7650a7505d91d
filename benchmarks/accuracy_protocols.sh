#!/usr/bin/env bash
# The accuracy numbers of the README's "How good", reproduced (seven hours on
# 2 cores when every cross-validation trained one network per fold; three since 2026-12-25 add some three hours, not yet timed). Every number comes from `gaitcast evaluate` on people or sessions the
# scored model never trained on, with the baselines in the same run (their window
# and K chosen on the model's own validation takes, never on scored ones).
# Output: JSON files in $OUT.
#   benchmarks/accuracy_protocols.sh [OUT_DIR]      (run from the project root)
set -euo pipefail
DATA=${GAITCAST_DATA:-../shared/data}
B=$DATA/bandai-namco-2/bvh
C=$DATA/cmu-locomotion
OUT=${1:-accuracy-results}
G=${GAITCAST:-.venv/bin/gaitcast}
LABEL='dataset-2_([a-z-]+)_'
PY=${PYTHON:-.venv/bin/python}
mkdir -p "$OUT"
validation() {  # the validation takes a model records in its provenance (held out by take)
    "$PY" -c "import sys; from gaitcast.models.learning.model_file import load_model
print(' '.join('$B/' + e['file'] for e in load_model(sys.argv[1]).meta['provenance']['validation_files']))" "$1"
}
# The headline: people never seen. CMU, five folds of whole subjects; each fold's
# model carries a learned estimator (the default one), and the HMM and the paper's
# reactive loop and per-phase candidates are scored beside it on the same frames.
PAPER="--compare hmm-reactive:estimator=hmm,reactive=true --compare hmm-phase:estimator=hmm,candidates=phase --compare hmm-paper:estimator=hmm,reactive=true,candidates=phase"
"$G" evaluate --cross-validate subjects --folds 5 --bvh "$C" $PAPER --json > "$OUT/cross_subject.json"
"$G" evaluate --cross-validate subjects --folds 5 --bvh "$C" --json --no-baselines --noise high --misalign 10 > "$OUT/cross_subject_noise.json"
# The ideal sensor (the true orientation) against the realistic one, the default since 2026-12-20.
"$G" evaluate --cross-validate subjects --folds 5 --bvh "$C" --sensor ideal --json > "$OUT/cross_subject_ideal.json"
# Sessions never seen: train on one corpus, score on the other (both directions).
"$G" evaluate --cross-corpus --bvh "$C" "$B" --label "$LABEL" --json > "$OUT/cross_corpus.json"
# The README's CMU -> Bandai row: the bundled default on every third Bandai take, and
# what each change of 2026-12-20 did (a model without it, on the same takes).
THIRD=$(ls "$B"/*.bvh | awk 'NR % 3 == 1')
"$G" evaluate --model default --bvh $THIRD --train-dir "$C" --label "$LABEL" --json > "$OUT/cmu_to_bandai.json"
"$G" evaluate --model default --bvh $THIRD --label "$LABEL" --json --no-baselines --sensor ideal > "$OUT/cmu_to_bandai_ideal.json"
"$G" evaluate --model default --bvh $THIRD --label "$LABEL" --json --no-baselines --noise high --misalign 10 > "$OUT/cmu_to_bandai_noise.json"
for change in "--sensor ideal" "--anti-alias 0" "--floor-window 0" "--motion-cutoff 6"; do
    name=$(echo "$change" | tr -cd 'a-z0-9')
    "$G" train --bvh "$C" --learned $change -o "$OUT/changed_$name.gcm" --json > "$OUT/changed_${name}_train.json"
    "$G" evaluate --model "$OUT/changed_$name.gcm" --bvh $THIRD --label "$LABEL" --json --no-baselines > "$OUT/cmu_to_bandai_changed_$name.json"
done
# Within the Bandai session, by style (its three actors are not labelled): train on
# four styles, score on two (youthful, the third, chose the runtime's defaults).
"$G" train --bvh $(ls "$B"/*.bvh | grep -E '_(active|exhausted|feminine|normal)_') -o "$OUT/style.gcm" --json > "$OUT/style_train.json"
"$G" evaluate --model "$OUT/style.gcm" --bvh $(ls "$B"/*.bvh | grep -E '_(elderly|masculine)_') --label "$LABEL" --json > "$OUT/b.json"
# Confidence on a behaviour no model saw (walking backwards), on people never seen,
# against the known behaviours of the same people; and without the familiarity.
"$G" evaluate --cross-validate subjects --folds 5 --only-folds 1,2 --hold-out-behaviour backwards --no-baselines --compare plain:novelty=false --bvh "$C" --json > "$OUT/cross_subject_without_backwards.json"
# The same within the Bandai session (its takes of the behaviour held out, against held-out takes of those it knows).
for held in _run_ walk-turn; do
    name=${held//[-_]/}
    "$G" train --bvh $(ls "$B"/*.bvh | grep -v -- "$held") -o "$OUT/no$name.gcm" --json > "$OUT/no${name}_train.json"
    "$G" evaluate --model "$OUT/no$name.gcm" --bvh $(ls "$B"/*.bvh | grep -- "$held" | awk 'NR % 4 == 1') --label "$LABEL" --json --no-baselines > "$OUT/no${name}_unseen.json"
    "$G" evaluate --model "$OUT/no$name.gcm" --bvh $(validation "$OUT/no$name.gcm") --label "$LABEL" --json --no-baselines > "$OUT/no${name}_known.json"
done
echo "wrote $OUT/"
