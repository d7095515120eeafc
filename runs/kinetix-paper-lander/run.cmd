#!/bin/bash
# hard_lunar_lander at the paper's data size (issue 45 item 1); resumable: rerun this file.
# The policy is trained (1,022,235 paper-protocol transitions, 16,000 steps of batch 512: this
# folder's policy/weak files, copied into the checkpoint folder resume-to.txt names, see
# runs/README.md), so the first command only loads it, and the 42 cells of the paper's methods
# are in out/. What is left runs on both cores: the training-time twin on core 0 while this
# core collects A2C2's base chunks, trains its head and sweeps its cells; then the twin's cells
# as two shards, one per core (each skips the cells already in the whole run's file), merged;
# then the modes.
cd "$(dirname "$0")/../.."  # the checkout
source .venv/bin/activate
FLAGS="--preset cpu-paper-data --levels hard_lunar_lander --levels-dir ../shared/kinetix_levels --devices 1 --out ../sweeps/paper_lander --bench-transitions 1015808 --bench-train-steps 16000 --bench-train-batch-size 512"
SWEEP="--bench-rollouts 512"  # what only the sweeping commands read (rtc kinetix modes refuses it)
METHODS=naive,rtc,hard,bid,te_sparse,synchronous
ALL=$METHODS,a2c2,rtc_a2c2,training_time
rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --policies-only || exit 1
taskset -c 0 rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,training_time --policies-only &
twin=$!
rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,a2c2,rtc_a2c2 || exit 1
wait $twin || exit 1
taskset -c 0 rtc kinetix run $FLAGS $SWEEP --bench-methods $ALL --shard 1/2 &
other=$!
rtc kinetix run $FLAGS $SWEEP --bench-methods $ALL --shard 0/2 || exit 1
wait $other || exit 1
rtc kinetix run $FLAGS $SWEEP --bench-methods $ALL --merge || exit 1
rtc kinetix modes $FLAGS
