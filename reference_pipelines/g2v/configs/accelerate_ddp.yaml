# accelerate launch --config_file accelerate_ddp.yaml -m v2g.reference_pipelines.g2v.train --data DATA --base BASE --output-dir OUT
# Two GPUs (the paper trained on two RTX PRO 6000 Blackwell), plain DDP, BF16. With batch_per_device 1 the trainer
# accumulates 8 / (1 x 2) = 4 micro-batches per optimiser step (effective batch 8).
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 2
machine_rank: 0
gpu_ids: all
mixed_precision: bf16
downcast_bf16: 'no'
dynamo_config: {}
rdzv_backend: static
same_network: true
main_training_function: main
use_cpu: false
