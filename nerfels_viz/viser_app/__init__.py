"""The viser browser app of nerfels (``nerfels view``): pick a pair, run a method in a
worker thread, and step through the inversion of each Nerfel and the joint
refinement; or replay a saved event history without solving.

    from nerfels_viz.viser_app import ViewerApp
    app = ViewerApp("out/room0", model="model.pt", pairs_csv="pairs.csv", port=0)
    print(app.url)
    app.wait()          # until Ctrl-C

- ``app``: ``ViewerApp`` (server, scene nodes, GUI; ``SCENE_NODES`` names the nodes);
- ``state``: ``Timeline``, the pure-python replay model (events -> global steps);
- ``worker``: ``SolveWorker`` (a solve in a thread) and ``FixedInitialPose`` (start a
  refining method from a dragged pose).
"""

from nerfels_viz.viser_app.app import SCENE_NODES, ViewerApp
from nerfels_viz.viser_app.state import Timeline

__all__ = ["ViewerApp", "Timeline", "SCENE_NODES"]
