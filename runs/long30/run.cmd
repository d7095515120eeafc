#!/bin/bash
# Long chunks at H = 30 (issue 47 item 3), the fast suite: policies, the training-time, A2C2 and
# VLASH variants, then the sweep; resumable (every stage is cached under --out): rerun this file.
# On a fresh machine it starts over (~3 h of a free core); when done, commit out/'s
# results-long30.csv and experts-long30.json under docs/results/follow-ups/long30/.
cd "$(dirname "$0")/../.."  # the checkout
source .venv/bin/activate
rtc bench --preset long30 --out ../sweeps/long30/out
