"""3D Gaussian Splatting for the reference pipeline: the Gaussians, density control, Adam, the photometric loss,
one training step, PLY files and checkpoints. Knows nothing of restorers, V2G or the co-refinement loop.

- :mod:`.gaussians`: :class:`~.gaussians.GaussianModel` and the initial points;
- :mod:`.densify`: clone / split / prune (3DGS density control);
- :mod:`.optim`: the per-parameter Adam groups and the position learning-rate schedule;
- :mod:`.photometric`: ``(1 - lambda) L1 + lambda D-SSIM``, PSNR;
- :mod:`.trainer`: :class:`~.trainer.SceneTrainer` (one step over a batch of views, plus an optional extra term);
- :mod:`.ply`: the standard 3DGS PLY layout;
- :mod:`.checkpoint`: atomic writes and checkpoint files.
"""
