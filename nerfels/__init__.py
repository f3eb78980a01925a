"""nerfels: camera pose estimation with Nerfels (Avraham et al., CVPR 2022 workshops).

Importing this package is cheap and has no side effects: it does not import torch,
viser or rerun, set global flags or install logging handlers.  Import the
sub-packages you need (``nerfels.geometry``, ``nerfels.data``, ...).
"""

__version__ = "0.1.0"
