"""Image formation through a 3×4 camera matrix P (book appendix A): the bottom layer shared by
camera recovery, posing, deformation and preview.

* :class:`CameraMatrix` — the one camera value type (constructors from a matrix, K/R/C, an
  affine model, a look-at, a UsdGeomCamera; project, depths, rays, decompose, to USD).
* :mod:`~vdusd.camera.projection` — projection, depth, the normal form of P, the look-at rule.
* :mod:`~vdusd.camera.matrix` — decomposition and P <-> UsdGeomCamera (conform window).
* :mod:`~vdusd.camera.rays` — back-projection (eq. 3.7-3.8).
* :mod:`~vdusd.camera.conform` — CameraUtil's conform-window policies.
"""

from vdusd.camera.camera_matrix import CameraMatrix
from vdusd.camera.conform import USDVIEW_POLICY, ConformWindowPolicy

__all__ = ["USDVIEW_POLICY", "CameraMatrix", "ConformWindowPolicy"]
