"""Restorers: rendered clip -> restored clip (none, classical, oracle; G2V plugs in); simulated artefacts."""
