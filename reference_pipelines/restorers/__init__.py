"""Restorers: rendered clip -> restored clip (none, classical, oracle; G2V plugs in), and simulated artefacts."""
