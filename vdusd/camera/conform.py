"""Conforming a camera's window to an image's aspect ratio (OpenUSD's CameraUtil conform-window
policies), without the imaging libraries.

A UsdGeomCamera's apertures give a window of some aspect ratio; an image of W×H square pixels
has aspect W / H. When the two differ, a viewer must change the window: usdview, looking
through a scene camera, widens it so the whole aperture stays visible (``Fit``), as does
UsdRenderSettings' default ``aspectRatioConformPolicy = expandAperture``. The policies and
their rule are those of ``CameraUtilConformWindowPolicy`` / ``CameraUtilConformedWindow``
(pxr/imaging/cameraUtil/conformWindow.h), which the usd-core wheel does not ship
(``from pxr import CameraUtil`` fails there), so they are re-implemented here:

* ``matchVertically``: keep the window's height, set its width to height × aspect;
* ``matchHorizontally``: keep the width, set the height to width / aspect;
* ``fit``: whichever of the two makes the window larger (the whole aperture stays visible);
* ``crop``: whichever makes it smaller (the image is filled, part of the aperture is cut);
* ``dontConform``: keep the window; the image then has non-square pixels.

The window keeps its centre (the aperture offsets are unchanged), as CameraUtil does for a
GfRange2d window, a GfFrustum and a GfCamera.
"""

from __future__ import annotations

import enum

from pxr import Gf

from vdusd.errors import VdError

__all__ = ["USDVIEW_POLICY", "ConformWindowPolicy", "conform_policy", "conformed_window"]


class ConformWindowPolicy(enum.StrEnum):
    """How a window is conformed to a target aspect ratio (CameraUtilConformWindowPolicy)."""

    MATCH_VERTICALLY = "matchVertically"
    MATCH_HORIZONTALLY = "matchHorizontally"
    FIT = "fit"
    CROP = "crop"
    DONT_CONFORM = "dontConform"


#: The policy usdview applies when looking through a scene camera (the whole aperture fits in
#: the viewport), and the default of UsdRenderSettings' aspectRatioConformPolicy.
USDVIEW_POLICY = ConformWindowPolicy.FIT

#: Other accepted spellings: CameraUtil's enum names and UsdRenderSettings'
#: ``aspectRatioConformPolicy`` tokens (adjustApertureWidth changes the width, i.e. matches
#: vertically; adjustPixelAspectRatio keeps the aperture and changes the pixels).
_ALIASES: dict[str, ConformWindowPolicy] = {
    "MatchVertically": ConformWindowPolicy.MATCH_VERTICALLY,
    "MatchHorizontally": ConformWindowPolicy.MATCH_HORIZONTALLY,
    "Fit": ConformWindowPolicy.FIT,
    "Crop": ConformWindowPolicy.CROP,
    "DontConform": ConformWindowPolicy.DONT_CONFORM,
    "expandAperture": ConformWindowPolicy.FIT,
    "cropAperture": ConformWindowPolicy.CROP,
    "adjustApertureWidth": ConformWindowPolicy.MATCH_VERTICALLY,
    "adjustApertureHeight": ConformWindowPolicy.MATCH_HORIZONTALLY,
    "adjustPixelAspectRatio": ConformWindowPolicy.DONT_CONFORM,
}


def conform_policy(policy: ConformWindowPolicy | str | object) -> ConformWindowPolicy:
    """``policy`` as a ConformWindowPolicy: a member, its value (``"fit"``), a CameraUtil
    enum name (``"Fit"``, or a ``pxr.CameraUtil`` enum value where that module exists) or a
    UsdRenderSettings aspectRatioConformPolicy token (``"expandAperture"``); VdError else."""
    if isinstance(policy, ConformWindowPolicy):
        return policy
    name = policy if isinstance(policy, str) else getattr(policy, "displayName", None)
    if isinstance(name, str):
        if name in _ALIASES:
            return _ALIASES[name]
        try:
            return ConformWindowPolicy(name)
        except ValueError:
            pass
    choices = ", ".join(p.value for p in ConformWindowPolicy)
    raise VdError(f"unknown conform-window policy {policy!r}; expected one of {choices} "
                  "(or a UsdRenderSettings aspectRatioConformPolicy token)")


def _resolve(aspect: float, policy: ConformWindowPolicy, target_aspect: float
             ) -> ConformWindowPolicy:
    """matchVertically or matchHorizontally for a window of ``aspect`` (width / height)."""
    if policy in (ConformWindowPolicy.MATCH_VERTICALLY, ConformWindowPolicy.MATCH_HORIZONTALLY):
        return policy
    # Fit widens a window narrower than the target (keep its height), Crop narrows a wider one.
    if (policy is ConformWindowPolicy.FIT) != (aspect > target_aspect):
        return ConformWindowPolicy.MATCH_VERTICALLY
    return ConformWindowPolicy.MATCH_HORIZONTALLY


def conformed_window(window: Gf.Range2d | Gf.Vec2d, policy: ConformWindowPolicy | str,
                     target_aspect: float) -> Gf.Range2d | Gf.Vec2d:
    """The window conformed to ``target_aspect`` (width / height) by ``policy`` (module
    docstring): a Gf.Range2d window keeps its centre; a Gf.Vec2d is a (width, height) size,
    e.g. the apertures. A zero height counts as aspect 1 and a zero target aspect leaves the
    matched size unchanged, as in CameraUtil."""
    policy = conform_policy(policy)
    if policy is ConformWindowPolicy.DONT_CONFORM:
        return Gf.Range2d(window) if isinstance(window, Gf.Range2d) else Gf.Vec2d(window)
    target = float(target_aspect)
    if isinstance(window, Gf.Range2d):
        size = window.GetSize()
        w, h = float(size[0]), float(size[1])
    else:
        w, h = float(window[0]), float(window[1])
    aspect = w / h if h != 0.0 else 1.0
    horizontal = _resolve(aspect, policy, target) is ConformWindowPolicy.MATCH_HORIZONTALLY
    if horizontal:
        w2, h2 = w, (w / target if target != 0.0 else w)
    else:
        w2, h2 = h * target, h
    if not isinstance(window, Gf.Range2d):
        return Gf.Vec2d(w2, h2)
    lo, hi = window.GetMin(), window.GetMax()
    c = (lo + hi) / 2.0
    if horizontal:  # the matched extent is kept exactly, the other one about the centre
        return Gf.Range2d(Gf.Vec2d(lo[0], c[1] - h2 / 2.0), Gf.Vec2d(hi[0], c[1] + h2 / 2.0))
    return Gf.Range2d(Gf.Vec2d(c[0] - w2 / 2.0, lo[1]), Gf.Vec2d(c[0] + w2 / 2.0, hi[1]))
