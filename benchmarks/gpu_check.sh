#!/usr/bin/env bash
# The checks that need a CUDA GPU, as one command (about 10 minutes on one H100-class GPU):
#   1. the CUDA tests of training, inference and evaluation (tests/test_cuda.py);
#   2. the paper preset's training step and control step on the GPU, fp32 and bf16, 1 and 7
#      decoder layers (benchmarks/bench_act_speed.py --device cuda);
#   3. with --transfer-cube MINUTES: the paper-scale Transfer Cube run: 50 scripted episodes at
#      480x640, the paper preset trained on the GPU for MINUTES with success measured on 10
#      validation rollouts every 1000 steps (success.png: the time to 90 %), then 50 test
#      rollouts of the checkpoint chosen by validation success.
# Logs go to $OUT (default gpu_check/). Run from the repository root, alohakit installed.
set -uo pipefail
OUT=${OUT:-gpu_check}
mkdir -p "$OUT"
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
minutes=0
if [[ "${1:-}" == "--transfer-cube" ]]; then minutes=${2:?--transfer-cube needs MINUTES}; fi

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
python -m pytest -q tests/test_cuda.py 2>&1 | tee "$OUT/tests.log"
python benchmarks/bench_act_speed.py --device cuda --threads 8 --iters 10 --control-iters 50 --skip-curve \
    --cases paper-1cam-fp32 paper-1cam-bf16 paper1dec-1cam-fp32 paper1dec-1cam-bf16 2>&1 | tee "$OUT/speed.log"

if (( minutes > 0 )); then
    data=$OUT/transfer_cube_480x640 run=$OUT/paper_run
    alohakit record-sim --task transfer_cube --episodes 50 --out "$data" --workers "$(nproc)" --no-progress \
        2>&1 | tee "$OUT/record.log"
    # The paper preset from scratch (no ImageNet weights travel): its frozen batch norm would
    # never normalize, so GroupNorm at the cpu preset's rates. SIGINT at the time limit: the
    # trainer stops cleanly, its checkpoints written.
    start=$(date +%s)
    timeout -s INT "$((minutes * 60))" alohakit train --data "$data" --out "$run" --preset paper --device cuda \
        --set backbone_norm=group --lr 1e-4 --set lr_backbone=1e-4 --steps 100000 \
        --eval-every 1000 --eval-episodes 10 --select success 2>&1 | tee "$OUT/train.log"
    echo "trained for $(( $(date +%s) - start )) s" | tee -a "$OUT/train.log"
    alohakit eval --run "$run" --checkpoint best --episodes 50 --device cuda --workers 8 \
        --out "$OUT/test.json" 2>&1 | tee "$OUT/eval.log"
    cp "$run"/success.png "$run"/loss.png "$OUT"/ 2>/dev/null || true
fi
