#!/bin/bash
# Lever comparison of issue 10: 40 training episodes (the first 40 of data/train.h5), batch 10
# (4 updates/epoch), 100 epochs each (20 for the bf16 throughput run), one thread (the other core
# trains the long run), probe every 50 epochs on 10 train + 10 val episodes.
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
while pgrep -f "out runs/sweep/m100_layout_adamw_lr2e3 " > /dev/null; do sleep 10; done  # started by an earlier copy
common="--data data/train40.h5 --preset cpu --threads 1 --batch-size 10 --probe-every 50 --probe-data data/val.h5 --probe-episodes 10 --no-progress --set posterior_sigma_init=0.1"
run() { name=$1; shift; [ -f runs/sweep/$name/probe.jsonl ] && return; .venv/bin/vpc-stack train $common --out runs/sweep/$name "$@" > runs/sweep/$name.log 2>&1; }
mkdir -p runs/sweep
run m100 --epochs 100 --set motor_weight=100
run m100_layout_adamw --epochs 100 --set motor_weight=100 --set layout_weight=1000 --set optimizer=adamw
run m100_layout_adamw_lr2e3 --epochs 100 --set motor_weight=100 --set layout_weight=1000 --set optimizer=adamw --set lr=0.002 --set warmup_updates=40
run m100_layout --epochs 100 --set motor_weight=100 --set layout_weight=1000
run m100_layout_adamw_bf16 --epochs 20 --set motor_weight=100 --set layout_weight=1000 --set optimizer=adamw --set autocast_bf16=true
run m100_layout_adamw_nofb --epochs 100 --set motor_weight=100 --set layout_weight=1000 --set optimizer=adamw --set feedback_grad=false
