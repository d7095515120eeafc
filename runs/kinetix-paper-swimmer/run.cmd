#!/bin/bash
# mjc_swimmer at the paper's data size (issue 45 item 1); resumable: rerun this file.
# The policy is trained (copy this folder's checkpoint files in first: runs/README.md), so the
# first sweep needs no data; the training-time twin (a second 16k-step training) comes after it.
cd "$(dirname "$0")/../.."  # the checkout
source .venv/bin/activate
FLAGS="--preset cpu-paper-data --levels mjc_swimmer --levels-dir ../shared/kinetix_levels --devices 1 --out ../sweeps/paper_swimmer --bench-transitions 1015808 --bench-train-steps 16000 --bench-train-batch-size 512 --bench-rollouts 512"
rtc kinetix run $FLAGS --bench-methods naive,rtc,hard,bid,te_sparse,synchronous \
  && rtc kinetix run $FLAGS --bench-methods naive,rtc,hard,bid,te_sparse,synchronous,training_time \
  && rtc kinetix modes $FLAGS --bench-methods naive,rtc,hard,bid,te_sparse,synchronous,training_time
