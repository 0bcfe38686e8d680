"""The Bi-FlowGS co-refinement loop (paper section 3.3): trajectories, restoration rounds, pseudo-views and the V2G
term, on top of :mod:`..gs`.

- :mod:`.trajectories`: the pseudo-view camera paths (appendix A.3);
- :mod:`.pseudo_views`: :class:`~.pseudo_views.PseudoViews`, the round's frames, cameras and cached target depths;
- :mod:`.corefine`: :class:`~.corefine.CoRefinement`, one run of the loop with checkpoints and resume.
"""
