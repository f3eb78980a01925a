"""The viser browser app of nerfels (``nerfels view``): pick a pair, run a method in a
worker thread, and step through the inversion of each Nerfel and the joint
refinement; or replay a saved event history without solving.

    from nerfels_viz.viser_app import ViewerApp
    app = ViewerApp("out/room0", model="model.pt", pairs_csv="pairs.csv", port=0)
    print(app.url)
    app.wait()          # until Ctrl-C

- ``app``: ``ViewerApp`` (checks, binding, serving; composes the three below);
- ``scene``: ``Scene``, the 3D scene nodes (``SCENE_NODES`` names them);
- ``panels``: the GUI, one module per panel (``panels.PANELS``);
- ``controller``: ``Controller``, the pair, the timeline and the solve, one at a time;
- ``state``: ``Timeline``, the pure-python replay model (events -> global steps);
- ``worker``: ``SolveWorker`` (a ``nerfels.pipeline.PairRun`` solved in a thread);
- ``compare``: ``CompareWorker`` (several methods solved in turn) and ``Lockstep`` (their
  events on one iteration axis), behind the Compare tab;
- ``browser``: headless Chromium through Selenium (``screenshots``, the browser test).
"""

from nerfels_viz.viser_app.app import SCENE_NODES, ViewerApp
from nerfels_viz.viser_app.state import Timeline

__all__ = ["ViewerApp", "Timeline", "SCENE_NODES"]
