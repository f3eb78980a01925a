"""nerfels_viz: visual debugging for nerfels (rerun recordings, the viser app).

Depends on ``nerfels``; the core never imports this package.  The recording sink and
the browser app arrive with the visual-debugging issue; until then this package only
defines its place in the project.
"""

__version__ = "0.1.0"
