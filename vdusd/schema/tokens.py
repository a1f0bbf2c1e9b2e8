"""Tokens of the vdusd schema (allowed values and names), mirroring what usdGenSchema generates.

The tuples of valid values (SELECTIONS, METRICS, PROJECTIONS) are not copies: they come from the
schema registry's allowedTokens through :mod:`vdusd.schema.rules`.
"""

from __future__ import annotations

from vdusd.schema.rules import METRICS, PROJECTIONS, SELECTIONS


class Tokens:
    """Token values used by the vdusd schema. Attribute names are the `vd:` namespaced names."""

    # prim type names
    VdViewSpace = "VdViewSpace"
    VdKeyView = "VdKeyView"
    VdPoseSample = "VdPoseSample"
    VdCameraPath = "VdCameraPath"
    VdViewDependentAPI = "VdViewDependentAPI"
    VdReachConeAPI = "VdReachConeAPI"
    VdLatticeBindingAPI = "VdLatticeBindingAPI"
    VdLatticeAPI = "VdLatticeAPI"
    VdSamplingTimeAPI = "VdSamplingTimeAPI"
    VdBakeWeightsAPI = "VdBakeWeightsAPI"
    VdKeyViewWeightAPI = "VdKeyViewWeightAPI"
    VdProvenanceAPI = "VdProvenanceAPI"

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
    vdPoseVariantSet = "vd:poseVariantSet"
    # VdReachConeAPI (the per-joint arrays share this prefix)
    vdReachConePrefix = "vd:reachCone:"
    # VdLatticeBindingAPI / VdLatticeAPI (the primvar names without "primvars:")
    vdLattice = "vd:lattice"
    vdLatticeCell = "vd:lattice:cell"
    vdLatticeBary = "vd:lattice:bary"
    vdLatticeBone = "vd:lattice:bone"
    vdLatticeJointIndices = "vd:lattice:jointIndices"
    vdLatticeJointWeights = "vd:lattice:jointWeights"
    vdLatticeJoints = "vd:lattice:joints"
    # VdBakeWeightsAPI
    vdKeyViewNames = "vd:keyViewNames"
    vdKeyWeights = "vd:keyWeights"
    vdPoseNames = "vd:poseNames"
    vdPoseWeights = "vd:poseWeights"
    # VdKeyViewWeightAPI (primvar name without "primvars:")
    vdWeight = "vd:weight"


__all__ = ["METRICS", "PROJECTIONS", "SELECTIONS", "Tokens"]
