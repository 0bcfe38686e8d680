# DeepSpeed ZeRO-2 for the 5B backbone (optimizer states and gradients sharded over the GPUs, parameters replicated).
# Needs `pip install 'v2g[g2v-deepspeed]'`. The DeepSpeed JSON is not named here: the trainer loads the packaged
# deepspeed_zero2.json (or --deepspeed-config FILE) and fills its "auto" batch, accumulation and clipping entries
# from its own values, so this file works from any working directory and for any GPU count. Run the stages as
# separate launches (a DeepSpeed engine cannot swap optimisers in-process; --stage both is refused):
#   accelerate launch --config_file $(python -c "from v2g.reference_pipelines.g2v.distributed import config_path; \
#       print(config_path('accelerate_deepspeed_zero2.yaml'))") -m v2g.reference_pipelines.g2v.train --stage 1 ...
#   ... -m v2g.reference_pipelines.g2v.train --stage 2 --init-g2v OUT/g2v-stage1.safetensors ...
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  zero_stage: 2
  zero3_init_flag: false
num_machines: 1
num_processes: 2
machine_rank: 0
mixed_precision: bf16
rdzv_backend: static
same_network: true
main_training_function: main
use_cpu: false
