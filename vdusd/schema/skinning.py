"""Inert skinning: how a layer that writes posed points keeps UsdSkel from skinning them again.

A bake (and a pose variant other than ``rest``) writes a skinned mesh's *posed* points in the
mesh's own space. If the mesh stayed bound, every UsdSkel-aware consumer (UsdSkel.BakeSkinning,
UsdSkel.Cache / usdview's skinning, Blender's USD importer with its Armature modifier) would
skin those points again by the skeleton's current pose: with rest != bind (or any animation)
the character would move twice. So where posed points are written, the same spec makes the
mesh's skinning inert with one opinion: ``skel:skeleton`` with an explicit empty target list.
UsdSkel then binds no skeleton to the mesh (an authored empty list also blocks one inherited
from an ancestor), so UsdSkel.BakeSkinning and UsdSkel.Cache leave its points alone, and
Blender 5's importer gives it no Armature modifier. SkelBindingAPI stays applied and the joint
influences (``primvars:skel:jointIndices`` / ``jointWeights``, ``skel:geomBindTransform``) stay
authored underneath (UsdSkel's stock validator requires the API wherever those are), so removing
the layer (or selecting the ``rest`` variant) gives the asset back exactly as it was. Measured
on the BCN fixture with its 80-frame animation: UsdSkel.BakeSkinning changes the composed
points by 0, and Blender's evaluated vertices equal them to 0.

Strength: an opinion in a variant is weaker than a *local* opinion of the same prim. A pose
variant can make the binding inert only when the asset's binding comes from a weaker arc (the
asset referenced or payloaded under the shot, as ``vdusd init`` does), not when the asset
file is a sublayer of the shot. The bake layer is a strongest sublayer, so it always wins.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from pxr import Pcp, Sdf, Usd, UsdGeom, UsdSkel

SKEL_SKELETON = "skel:skeleton"


def bound_skeleton(prim: Usd.Prim) -> Usd.Prim | None:
    """The Skeleton prim UsdSkel would skin `prim` with (its own or inherited ``skel:skeleton``,
    SkelBindingAPI applied, joint influences authored), or None when `prim` is not skinned
    (an explicitly empty ``skel:skeleton`` binds none)."""
    if not prim or not prim.HasAPI(UsdSkel.BindingAPI):
        return None
    binding = UsdSkel.BindingAPI(prim)
    indices = binding.GetJointIndicesPrimvar()
    if not indices or not indices.HasAuthoredValue():
        return None
    skel = binding.GetInheritedSkeleton()
    return skel.GetPrim() if skel else None


def is_skinned(prim: Usd.Prim) -> bool:
    """True when UsdSkel would skin `prim` (see :func:`bound_skeleton`)."""
    return bound_skeleton(prim) is not None


def has_joint_influences(prim: Usd.Prim) -> bool:
    """True when `prim` authors joint influences (``primvars:skel:jointIndices``), whether or not
    its binding is currently inert: the meshes whose posed points need inert skinning."""
    attr = prim.GetAttribute("primvars:skel:jointIndices")
    return bool(attr and attr.HasAuthoredValue())


def author_inert_skinning(spec: Sdf.PrimSpec) -> None:
    """Author into `spec` (an over of a skinned mesh, or a variant's prim spec) the opinion that
    makes the mesh's skinning inert: ``skel:skeleton`` with an explicit empty target list."""
    rel = (spec.relationships[SKEL_SKELETON] if SKEL_SKELETON in spec.relationships
           else Sdf.RelationshipSpec(spec, SKEL_SKELETON, custom=False))
    rel.targetPathList.ClearEditsAndMakeExplicit()


def skinning_is_inert(prim: Usd.Prim) -> bool:
    """True when `prim` has joint influences authored but UsdSkel would not skin it (its
    binding made inert, e.g. by :func:`author_inert_skinning`)."""
    return has_joint_influences(prim) and not is_skinned(prim)


def _strength_order(node: Pcp.NodeRef):
    """The nodes of a prim index, strongest first (pre-order: a node, then its children)."""
    yield node
    for child in node.children:
        yield from _strength_order(child)


def authored_skeleton(prim: Usd.Prim) -> Sdf.Path | None:
    """The Skeleton the asset binds `prim` to, looking past inert-skinning blocks: the first
    non-empty ``skel:skeleton`` opinion in strength order on `prim` (an explicitly empty one,
    :func:`author_inert_skinning`'s, is skipped), else on its nearest ancestor with one, mapped
    into the stage's namespace; None when no opinion names one."""
    p = prim
    while p and not p.IsPseudoRoot():
        index = p.GetPrimIndex()
        for node in _strength_order(index.rootNode):
            if node.isInert or not node.hasSpecs:
                continue
            for layer in node.layerStack.layers:
                spec = layer.GetRelationshipAtPath(node.path.AppendProperty(SKEL_SKELETON))
                if spec is None:
                    continue
                lo = spec.targetPathList
                items = (list(lo.explicitItems) if lo.isExplicit else
                         [*lo.prependedItems, *lo.addedItems, *lo.appendedItems])
                if items:
                    return node.mapToRoot.MapSourceToTarget(items[0])
        p = p.GetParent()
    return None


@contextmanager
def bindings_restored(stage: Usd.Stage) -> Iterator[list[Sdf.Path]]:
    """Within the block, every Mesh with joint influences whose binding a bake or a selected
    pose variant made inert is bound again to :func:`authored_skeleton` (an opinion in the
    stage's session layer), so code that skins the asset (posing from a shot that holds a bake)
    sees the binding the asset authors. Yields the meshes rebound; the session layer is
    restored on exit."""
    session = stage.GetSessionLayer()
    saved = session.ExportToString()
    rebound = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or not has_joint_influences(prim) or is_skinned(prim):
            continue
        skel = authored_skeleton(prim)
        if skel is None:
            continue
        spec = Sdf.CreatePrimInLayer(session, prim.GetPath())
        rel = (spec.relationships[SKEL_SKELETON] if SKEL_SKELETON in spec.relationships
               else Sdf.RelationshipSpec(spec, SKEL_SKELETON, custom=False))
        rel.targetPathList.explicitItems = [skel]
        rebound.append(prim.GetPath())
    try:
        yield rebound
    finally:
        if rebound:
            session.ImportFromString(saved)
