# The cpu recipe, faster: the same networks, data and observation settings as `cpu` (its base), with
# the training-speed levers measured in docs/benchmarks.md (benchmarks/train_throughput.py):
# - batch 128 instead of 64: at batch 64 a step is mostly fixed per-op cost on 2 cores (the UNet's
#   ~1,000 small ops), so twice the samples cost ~1.4x the time. Steps count at this batch: 3,200
#   steps here are 6,400 of `cpu`'s in samples; the learning rate is scaled by sqrt(2);
# - bf16 autocast (the convolutions and matmuls; weights, AdamW and the EMA stay float32) where the
#   CPU has native bf16 (AVX-512 BF16 / AMX): `auto`. An AVX2 CPU emulates bf16 (a pm_dp step took
#   3.5 s instead of 0.2 s on an AVX2 EPYC), so there `auto` is fp32 (measured: the same 88% as bf16);
# - AdamW fused into one kernel; the next batches gathered in a background thread; `last.pt`
#   written every 100 steps instead of every log step (a resume is exact from any of them).
# Measured at the cpu recipe's samples (dev seeds 100000+): pm_dp on free-view pick_cube 88% (cpu:
# 98%; 78-80% at batch 256), DP from the fixed camera 38% (cpu: 76%): fewer, larger steps cost
# success at this budget, so this is a faster recipe, not the same one faster.
# See docs/benchmarks.md#training-throughput.
base: cpu
batch_size: 128
lr: 7.0e-4
precision: auto
fused_adamw: true
prefetch: true
last_every: 100
