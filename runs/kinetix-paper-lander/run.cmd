#!/bin/bash
# hard_lunar_lander at the paper's data size (issue 45 item 1); resumable: rerun this file.
# The policy is trained (1,022,235 paper-protocol transitions, 16,000 steps of batch 512: this
# folder's policy/weak files, copied into the checkpoint folder resume-to.txt names, see
# runs/README.md), so the first command only loads it. The 42 cells run as two shards side by
# side, the second pinned to core 0 (each skips the cells already in its own file: out/ keeps
# them across machines), and are merged; then A2C2's head (its own collection of the policy's
# chunks) and its cells, the training-time twin and its cells, and the modes.
cd "$(dirname "$0")/../.."  # the checkout
source .venv/bin/activate
FLAGS="--preset cpu-paper-data --levels hard_lunar_lander --levels-dir ../shared/kinetix_levels --devices 1 --out ../sweeps/paper_lander --bench-transitions 1015808 --bench-train-steps 16000 --bench-train-batch-size 512"
SWEEP="--bench-rollouts 512"  # what only the sweeping commands read (rtc kinetix modes refuses it)
METHODS=naive,rtc,hard,bid,te_sparse,synchronous
rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --policies-only || exit 1
taskset -c 0 rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --shard 1/2 &
other=$!
rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --shard 0/2 \
  && wait $other \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --merge \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,a2c2,rtc_a2c2 \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,a2c2,rtc_a2c2,training_time \
  && rtc kinetix modes $FLAGS
