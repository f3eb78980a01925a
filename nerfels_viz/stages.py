"""The names of the solver stages the viewer and the scores tell apart (the ``stage`` of
``nerfels.solve.events``): one place below both ``scores`` and ``viser_app``."""

INVERSION = "inversion"  # nerfels.solve.inversion.STAGE: one stage per Nerfel
REFINE = "refine"  # the joint refinement (nerfels.solve.joint)

__all__ = ["INVERSION", "REFINE"]
