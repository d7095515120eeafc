#!/bin/bash
# mjc_swimmer at the paper's data size (issue 45 item 1); resumable: rerun this file.
# The policy is trained (this folder's policy/weak files) and part of the sweep is done (out/:
# the whole run's first cells and each shard's own, which every command below skips); copy both
# in first (runs/README.md). One core: the two shards one after the other, then the merge (all
# three done), then A2C2's head (issue 47; trained, its collection and head in the checkpoint
# folder) and its cells, then the training-time twin (a second 16k-step training, resumable by
# epoch from the --out's checkpoints; not kept here, a fresh machine trains it again) and its
# cells, then the modes.
cd "$(dirname "$0")/../.."  # the checkout
source .venv/bin/activate
FLAGS="--preset cpu-paper-data --levels mjc_swimmer --levels-dir ../shared/kinetix_levels --devices 1 --out ../sweeps/paper_swimmer --bench-transitions 1015808 --bench-train-steps 16000 --bench-train-batch-size 512"
SWEEP="--bench-rollouts 512"  # what only the sweeping commands read (rtc kinetix modes refuses it)
METHODS=naive,rtc,hard,bid,te_sparse,synchronous
rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --shard 0/2 \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --shard 1/2 \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS --merge \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,a2c2,rtc_a2c2 \
  && rtc kinetix run $FLAGS $SWEEP --bench-methods $METHODS,a2c2,rtc_a2c2,training_time \
  && rtc kinetix modes $FLAGS
