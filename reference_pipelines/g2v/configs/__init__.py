"""Accelerate and DeepSpeed configurations for G2V training (package data; pass with ``accelerate launch --config_file``)."""
