#!/usr/bin/env bash
# Distributed testing with torchrun (as mmdet3d's tools/dist_test.sh):
#   tools/dist_test.sh CONFIG CHECKPOINT NPROC [test.py arguments]
# NPROC processes per node: one per GPU, or CPU processes (gloo) on a
# machine without CUDA. PYTHON selects the interpreter (default: python).

CONFIG=$1
CHECKPOINT=$2
NPROC=$3
NNODES=${NNODES:-1}
NODE_RANK=${NODE_RANK:-0}
PORT=${PORT:-29500}
MASTER_ADDR=${MASTER_ADDR:-"127.0.0.1"}

PYTHONPATH="$(dirname $0)/..":$PYTHONPATH \
${PYTHON:-python} -m torch.distributed.run \
    --nnodes=$NNODES \
    --node_rank=$NODE_RANK \
    --master_addr=$MASTER_ADDR \
    --nproc_per_node=$NPROC \
    --master_port=$PORT \
    $(dirname "$0")/test.py \
    $CONFIG \
    $CHECKPOINT \
    --launcher pytorch \
    ${@:4}
