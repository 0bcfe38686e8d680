from __future__ import annotations

from v2g.demo import demo_clip, run_demo


def test_demo_clip_has_exact_depth_of_the_ground():
    frames, depth, cams = demo_clip(num_frames=2, height=24, width=32)
    assert frames.shape == (2, 3, 24, 32) and frames.min() >= 0 and frames.max() <= 1
    # bottom rows see the ground y = 1 from y = 0: z = fy / (v - cy) for the first (level) camera
    fy, cy = float(cams.K[0, 1, 1]), float(cams.K[0, 1, 2])
    v = 23.5
    assert abs(float(depth[0, 0, 23, 16]) - fy / (v - cy)) < 1e-4


def test_demo_depth_error_falls():
    result = run_demo(iterations=80, verbose=False)
    assert result["abs_rel_final"] < 0.5 * result["abs_rel_initial"]
