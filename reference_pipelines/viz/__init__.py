"""Pictures and video of the reference pipeline (matplotlib figures, H.264 clips), one concept per module:

- :mod:`.figure`: a matplotlib figure without pyplot's global state, saved atomically as PNG;
- :mod:`.maps`: colour-mapped depth and depth-error PNGs with a colour bar, image PNGs;
- :mod:`.grid`: a labelled grid of panels (images and colour-barred maps), e.g. the demo's comparison;
- :mod:`.flow`: optical flow as colour (the Middlebury / Baker et al. colour wheel) and the flow / mask figure;
- :mod:`.video`: H.264 mp4 that browsers play (imageio-ffmpeg).

matplotlib and imageio-ffmpeg are imported inside the functions (the ``pipeline`` extra), never at import time.
"""
