"""The reference Bi-FlowGS pipeline, installed as ``v2g.reference_pipelines``.

Never imported by ``import v2g``.
"""
