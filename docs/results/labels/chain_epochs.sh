#!/usr/bin/env bash
# Issue 33/36: the 90-epoch runs of run_epochs.sh on plan_path, then insert_stick, each evaluated
# on the test seeds only if it beats that task's earlier best candidate on the development seeds
# (the rule fixed before any of these ran: plan_path's best was next_event at 6,400 steps, 13/50;
# insert_stick's, next_event at 6,400 steps, 15/50).
set -euo pipefail
dev_n() { python -c "import json,sys; print(json.load(open(sys.argv[1]))['aggregated']['n_success'])" $1; }
for job in plan_path:13 insert_stick:15; do
  t=${job%%:*} best=${job##*:}
  TASK=$t bash docs/results/labels/run_epochs.sh
  n=$(dev_n outputs/labels/pm_dp-$t-next_event-fast90ep/eval_dev/eval_info.json)
  echo "$t: $n/50 on the development seeds against the earlier best $best/50"
  if [ "$n" -gt "$best" ]; then SPLIT=test TASK=$t bash docs/results/labels/run_epochs.sh; fi
done
