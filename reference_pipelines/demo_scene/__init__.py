"""The embedded demo scene: a procedural textured scene, an analytic ray caster and its oracle."""
