# DeepSpeed ZeRO-2 for the 5B backbone (optimizer states and gradients sharded over the GPUs, parameters replicated).
# Needs `pip install deepspeed`. Run the stages as separate launches (the stage switch rebuilds the optimiser):
#   accelerate launch --config_file accelerate_deepspeed_zero2.yaml -m v2g.reference_pipelines.g2v.train --stage 1 ...
#   accelerate launch --config_file accelerate_deepspeed_zero2.yaml -m v2g.reference_pipelines.g2v.train --stage 2 \
#       --init-g2v OUT/g2v-stage1.safetensors ...
# gradient_accumulation_steps here must equal 8 / (batch_per_device x num_processes) (4 for 2 GPUs).
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  deepspeed_config_file: deepspeed_zero2.json
  zero3_init_flag: false
num_machines: 1
num_processes: 2
machine_rank: 0
mixed_precision: bf16
rdzv_backend: static
same_network: true
main_training_function: main
use_cpu: false
