"""Prints the machine a benchmark ran on (shared by the benchmark scripts)."""

from __future__ import annotations

import os
import platform

import torch


def describe_machine() -> str:
    """One line: CPU model, cores, torch version and threads, and the GPU when one is used."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return (
        f"machine: {cpu}; {os.cpu_count()} cores; torch {torch.__version__} with {torch.get_num_threads()} "
        f"threads; {gpu}; python {platform.python_version()}"
    )
