#!/bin/bash
# Lever comparison of issue 10 against the shipped recipe (the cpu preset's defaults:
# role encoder warm-started on the layout read-out, motor weight 100, AdamW lr 2e-3):
# 40 training episodes (the first 40 of data/train.h5 = collect --split train --episodes 40 --seed 0),
# 60 epochs (240 updates at batch 10), 2 threads (the machine to itself), probe every 30 epochs on 10 train + 10 val episodes.
# Batch 10 (4 updates/epoch) unless the lever is the batch size. The data lever keeps the updates
# (240 at batch 10) and spends them on 300 episodes (8 epochs).
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
[ -f data/train40.h5 ] || .venv/bin/vpc-stack collect --split train --episodes 40 --seed 0 --out data/train40.h5 --no-progress
common="--preset cpu --threads 2 --probe-data data/val.h5 --probe-episodes 10 --no-progress"
run() { name=$1; shift; [ -f runs/sweep_recipe/$name/probe.jsonl ] && return; mkdir -p runs/sweep_recipe; /usr/bin/time -v .venv/bin/vpc-stack train $common --out runs/sweep_recipe/$name "$@" > runs/sweep_recipe/$name.log 2>&1; }
t40="--data data/train40.h5 --epochs 60 --probe-every 30"
run base $t40 --batch-size 10
run nofb $t40 --batch-size 10 --set feedback_grad=false
run anneal $t40 --batch-size 10 --set teacher_weight_start=0.5 --set teacher_anneal_epochs=50
run batch5 $t40 --batch-size 5
run data300 --data data/train.h5 --epochs 8 --probe-every 4 --batch-size 10
# the vision pathway's share back (the mental simulation's colours): a smaller motor weight (run 2026-12-17: no colours, worse motor fit)
run motor30 $t40 --batch-size 10 --set motor_weight=30.0
# more data at the same 240 updates: 1,200 episodes of the same train split (2 epochs), with the recipe
# the runs above had (role_cues=still, memory_init=grey were the defaults then; run 2026-12-18)
[ -f data/train1200.h5 ] || .venv/bin/vpc-stack collect --split train --episodes 1200 --seed 0 --out data/train1200.h5 --no-progress
run data1200 --data data/train1200.h5 --epochs 2 --probe-every 1 --batch-size 10 --set role_cues=still --set memory_init=grey
