"""The viser app's GUI panels, one module each.

A panel is a ``Panel`` subclass built with the app's controller (``Controller``): its
constructor adds its GUI elements (naming each in ``app.gui``) and wires their callbacks
to the controller; the controller calls its hooks when the shown timeline changes
(``on_timeline``) or the selected step moves (``on_step``), and runs its ``loop`` (if it
has one) in a thread of its own until the app closes.  ``PANELS`` lists them in page
order: a new panel is a new module here and one entry in that list.

- ``verdict.VerdictPanel``: the verdict on the shown run and the cameras' colour key, at the top;
- ``pairs.PairsPanel``: the pair list (the pairs CSV, or pairs searched in the background)
  and the trajectory, whose cameras a click makes a pair of;
- ``truth.TruthPanel``: the shown pair's ground truth against its matches (``nerfels truth``'s
  verdict, from ``--truth FILE`` or computed on demand);
- ``controls.ControlsPanel``: pair, method, features, options, gizmo start, Run, status;
- ``steps.StepsPanel``: the step slider, Play / Pause, speed, follow, the step's label;
- ``evidence.EvidencePanel`` (tab "Images"): the pair's images with keypoints, matches, inliers, grid, Nerfels, residuals; the Nerfels' scores;
- ``strips.StripsPanel`` (tab "Nerfels"): per Nerfel observed | rendered | planar | residual;
- ``plots.PlotsPanel`` (tab "Plots"): loss, pose error, inversion loss (uPlot);
- ``solver.SolverPanel`` (tab "Solver"): the refinement's damping, accepted steps, weighted costs, brightness;
- ``information.InformationPanel`` (tab "Pull"): at the selected step, each patch's pull, each term's
  covariance (ellipsoids of the camera centre in 3D) and cost slices, and the answer in words;
- ``codes.CodesPanel`` (tab "Codes"): the model's code t-SNE, the Nerfels' nearest codes marked;
- ``basin.BasinPanel`` (tab "Basin"): the pair's convergence basin mapped live, a cell's start replayed;
- ``compare.ComparePanel`` (tab "Compare"): several methods on one pair's matches and start, in lockstep.

``options`` is no panel: the refinement option fields the controls add (solver,
weighting, lambda, iterations) and the option dict of a run.
"""

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.basin import BasinPanel
from nerfels_viz.viser_app.panels.codes import CodesPanel
from nerfels_viz.viser_app.panels.compare import ComparePanel
from nerfels_viz.viser_app.panels.controls import ControlsPanel
from nerfels_viz.viser_app.panels.evidence import EvidencePanel
from nerfels_viz.viser_app.panels.information import InformationPanel
from nerfels_viz.viser_app.panels.pairs import PairsPanel
from nerfels_viz.viser_app.panels.plots import PlotsPanel
from nerfels_viz.viser_app.panels.solver import SolverPanel
from nerfels_viz.viser_app.panels.steps import StepsPanel
from nerfels_viz.viser_app.panels.strips import StripsPanel
from nerfels_viz.viser_app.panels.truth import TruthPanel
from nerfels_viz.viser_app.panels.verdict import VerdictPanel

PANELS: tuple[type[Panel], ...] = (VerdictPanel, PairsPanel, TruthPanel, ControlsPanel, StepsPanel, EvidencePanel, StripsPanel,
                                   PlotsPanel, SolverPanel, InformationPanel, CodesPanel, BasinPanel, ComparePanel)
"""The app's panels in page order (the right-hand controls, then the left dock's tabs)."""

__all__ = ["Panel", "PANELS", "VerdictPanel", "EvidencePanel", "PairsPanel", "ControlsPanel", "StepsPanel", "StripsPanel", "PlotsPanel",
           "SolverPanel", "InformationPanel", "CodesPanel", "BasinPanel", "ComparePanel", "TruthPanel"]
