#!/usr/bin/env bash
# Issue 34 on push_stick, with the trainings of the Tables 9-11 run (outputs/ablations_cpu, the
# paper's calibration noise sigma on the 7 numbers in training): each told a calibration off by
# 1 cm, 1 deg and 3 cm, 3 deg, on the test seeds 200000-200049 only (nothing is chosen here); the
# lifted Cal. DP trained exact also refined by the 5-pose routine, as pm_dp's rows of run_tasks.sh.
# Their exact-calibration cells are the Tables 9-11 cells (the same seeds). Resumable: a written
# cell is skipped. THREADS/WORKERS: 1 each beside other jobs.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
R=outputs/ablations_cpu/runs O=outputs/calib_error_noise
cell() {  # name run cell [eval flags...]
  local out=$O/$1/calib-$3-200000 run=$R/$2; shift 3
  [ -f $out/eval_info.json ] || anyview eval --checkpoint $run --task push_stick --episodes 50 --seed 200000 \
    --workers ${WORKERS:-1} --out $out "$@"
}
lifted0=cal_dp_lifted_scratch-push_stick-c8daa367a5
cell cal_dp_lifted-push_stick-sigma0 $lifted0 err1cm --calib-error 1cm,1deg
cell cal_dp_lifted-push_stick-sigma0 $lifted0 err3cm --calib-error 3cm,3deg
cell cal_dp_lifted-push_stick-sigma0 $lifted0 routine5-1cm --calib self --self-routine 5 --calib-error 1cm,1deg
cell cal_dp_lifted-push_stick-sigma0 $lifted0 routine5-3cm --calib self --self-routine 5 --calib-error 3cm,3deg --videos 2
for pair in pm_dp-push_stick-sigma0.01:pm_dp-push_stick-0cc272f22d pm_dp-push_stick-sigma0.1:pm_dp-push_stick-e93effd632 \
            cal_dp_lifted-push_stick-sigma0.01:cal_dp_lifted_scratch-push_stick-fdf8232755 \
            cal_dp_lifted-push_stick-sigma0.1:cal_dp_lifted_scratch-push_stick-b1434e3eb7; do
  cell ${pair%%:*} ${pair##*:} err1cm --calib-error 1cm,1deg
  cell ${pair%%:*} ${pair##*:} err3cm --calib-error 3cm,3deg
done
# Added after the cells above, before these ran: PM-DP trained exact in the same run, so that each
# method's three trainings come from one run.
cell pm_dp-push_stick-sigma0 pm_dp-push_stick-29cd145023 err1cm --calib-error 1cm,1deg
cell pm_dp-push_stick-sigma0 pm_dp-push_stick-29cd145023 err3cm --calib-error 3cm,3deg
