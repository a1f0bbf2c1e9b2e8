"""Tokens of the vdusd schema (allowed values and names), mirroring what usdGenSchema generates."""

from __future__ import annotations


class Tokens:
    """Token values used by the vdusd schema. Attribute names are the `vd:` namespaced names."""

    # prim type names
    VdViewSpace = "VdViewSpace"
    VdKeyView = "VdKeyView"
    VdPoseSample = "VdPoseSample"
    VdCameraPath = "VdCameraPath"
    VdViewDependentAPI = "VdViewDependentAPI"

    # vd:selection
    radial = "radial"
    kNearest = "kNearest"
    barycentric = "barycentric"
    # vd:metric
    geodesic = "geodesic"
    chordal = "chordal"
    envelope = "envelope"
    # vd:projection
    perspective = "perspective"
    affine = "affine"
    weakPerspective = "weakPerspective"
    scaledOrthographic = "scaledOrthographic"
    orthographic = "orthographic"

    # the default pose variant set
    vdPose = "vdPose"

    # property names
    vdTarget = "vd:target"
    vdSelection = "vd:selection"
    vdMetric = "vd:metric"
    vdThreshold = "vd:threshold"
    vdMaxKeyViews = "vd:maxKeyViews"
    vdAlpha = "vd:alpha"
    vdEpsilon = "vd:epsilon"
    vdLookAt = "vd:lookAt"
    vdUseSamplingOrder = "vd:useSamplingOrder"
    vdDirection = "vd:direction"
    vdCamera = "vd:camera"
    vdCameraMatrix = "vd:cameraMatrix"
    vdImageSize = "vd:imageSize"
    vdProjection = "vd:projection"
    vdSketch = "vd:sketch"
    vdDistance = "vd:distance"
    vdFocalLength = "vd:focalLength"
    vdSamplingTime = "vd:samplingTime"
    vdPose_ = "vd:pose"
    vdViewSpace = "vd:viewSpace"
    vdViewSpaces = "vd:viewSpaces"
    vdPoseVariantSet = "vd:poseVariantSet"


SELECTIONS = (Tokens.radial, Tokens.kNearest, Tokens.barycentric)
METRICS = (Tokens.geodesic, Tokens.chordal, Tokens.envelope)
PROJECTIONS = (Tokens.perspective, Tokens.affine, Tokens.weakPerspective,
               Tokens.scaledOrthographic, Tokens.orthographic)
