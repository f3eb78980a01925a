"""nerfels_viz: visual debugging for nerfels (rerun recordings, the viser app).

Depends on ``nerfels``; the core never imports this package (solvers only emit the
typed events of ``nerfels.solve.events`` to observers).

- ``nerfels_viz.rerun_sink``: ``RerunSink``, an observer that writes a rerun
  recording (``.rrd``, headless, through its own ``RecordingStream``) of a solve: the
  scene (reference depth points, reference / ground-truth / PnP / estimated query
  cameras, Nerfel spheres), per-patch observed / rendered / residual / mask images and
  every loss term and pose error per step on the ``refine_step`` and
  ``inversion_step`` timelines, with a blueprint built in code.  ``nerfels record``
  drives it for one pair or converts a saved event history.
"""

__version__ = "0.1.0"
