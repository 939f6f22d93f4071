#!/usr/bin/env bash
# Issue 32: `cpu_fast` at batch 256 (lr 1e-3, the same sqrt(batch) scaling that gives 7e-4 at 128),
# with the demonstrations-only recipe, on this AVX-512 BF16 host. Batch 128 is 1.7-1.8x the
# baseline's samples/s here (train_throughput_avx512_labels.json), short of 2x; batch 256 was
# >= 2x in every earlier round. The rule, fixed before any figure below was seen (README.md,
# "Batch 256"): one candidate per policy, no choice among variants; each at the samples of the
# batch-128 run that held (pm_dp: 90 epochs bind, 553k samples; DP: 614,400 samples), evaluated
# on the development seeds 100000-100049 and then once on the test seeds 200000-200049, whatever
# the development figure; it holds where the test figure is inside the `cpu` recipe's test
# interval (pm_dp 92%, 81.2-96.8; DP 70%, 56.2-80.9; results/speed/README.md).
# Resumable: a finished training resumes to its end at once, a finished evaluation is skipped.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source .venv/bin/activate
export MUJOCO_GL=egl OMP_WAIT_POLICY=PASSIVE
O=${O:-outputs/speed}
T=${THREADS:-1}
FREE=outputs/stores/pick_cube_default_300.zarr
FIXED=outputs/stores/pick_cube_fixed_200.zarr
[ -d $FREE ] || anyview generate --task pick_cube --episodes 300 --seed 0 --out $FREE --workers 1
[ -d $FIXED ] || anyview generate --task pick_cube --episodes 200 --seed 0 --view-space fixed --out $FIXED --workers 1
run() {  # name policy store view-space steps [overrides...]
  local name=$1 policy=$2 store=$3 space=$4 steps=$5; shift 5
  anyview train --policy $policy --dataset $store --out $O/$name --preset cpu_fast --max-steps $steps \
    batch_size=256 lr=1e-3 threads=$T "$@"
  for split in dev:100000 test:200000; do
    [ -f $O/$name/eval_${split%%:*}/eval_info.json ] || anyview eval --checkpoint $O/$name --task pick_cube \
      --episodes 50 --seed ${split##*:} --view-space $space --workers 1 --videos 2 --out $O/$name/eval_${split%%:*}
  done
}
for job in ${JOBS:-pm_b256 dp_b256}; do
  case $job in
    pm_b256) run $job pm_dp $FREE default 2400 ;;             # 90 epochs bind first (~2,160 steps)
    dp_b256) run $job dp $FIXED fixed 2400 epochs=1000 ;;     # 2,400 x 256 = 614,400 samples
  esac
done
