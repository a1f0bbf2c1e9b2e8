"""One click switches the whole character's key pose: a pose switch on the character root.

Where the key poses live (issue 11 b): each driven mesh keeps its own pose variant set (what
``vdusd pose`` and ``vdusd deform`` write and every query reads: the points of one mesh per
variant, read through composition). On top of those, :func:`author_pose_switch` writes one
variant set of the same name on the character root whose variants hold no geometry at all,
only the *variant selections* of every driven mesh::

    over "root" (variants = {string vdPose = "lean"}) {
        variantSet "vdPose" = {
            "lean" { over "Body" (variants = {string vdPose = "lean"}) {} ... }
            ...
        }
    }

Selecting ``vdPose = lean`` on the root in usdview (one click) selects ``lean`` on every mesh;
a selection authored on a mesh itself (stronger) still picks that mesh alone, and the per-mesh
variants stay readable exactly as before. The switch holds no points, so it can never disagree
with them, and a mesh added later only needs its own variants and a re-run of the switch.

Who writes it: ``vdusd init`` puts the ``rest`` variant of the switch in rest.usdc and selects
``rest`` on the root instead of on each mesh (a selection authored on the mesh itself would be a
local opinion, stronger than the switch, so the switch could never change it); ``vdusd pose``
adds its variant to the switch in the pose layer when every mesh the view space drives has it.
"""

from __future__ import annotations

from pxr import Sdf, Usd

from vdusd.errors import VdError
from vdusd.schema.pose_variants import pose_variant_names
from vdusd.schema.query import resolve_targets


def switch_root(view_space: Usd.Prim, meshes: list[Sdf.Path]) -> Sdf.Path:
    """The prim that carries the switch: the stage's defaultPrim when it holds every mesh,
    else the meshes' closest common ancestor."""
    default = view_space.GetStage().GetDefaultPrim()
    if default and all(m.HasPrefix(default.GetPath()) for m in meshes):
        return default.GetPath()
    common = meshes[0].GetParentPath()
    while not all(m.HasPrefix(common) for m in meshes):
        common = common.GetParentPath()
    return common


def author_pose_switch(view_space: Usd.Prim, layer: Sdf.Layer, *,
                       root: Sdf.Path | str | None = None,
                       only: list[str] | None = None) -> tuple[Sdf.Path, list[str]]:
    """Author into `layer` the pose switch of `view_space`'s driven meshes (every target, with
    Meshes under targeted groups) on `root` (default :func:`switch_root`): one variant per pose
    name that every driven mesh has (and, given `only`, that is in `only`), selecting it on
    each. Existing switch variants of those names are replaced; nothing else is touched.
    Returns (root path, variant names).

    VdError when the view space drives no mesh, the meshes name different pose variant sets,
    or they have no pose name in common."""
    file = layer.identifier
    targets = resolve_targets(view_space, mesh_descendants=True).targets
    if not targets:
        raise VdError("the view space drives no mesh (expected a vd:target)", file=file,
                      prim=str(view_space.GetPath()))
    sets = {t.variant_set for t in targets}
    if len(sets) != 1:
        raise VdError(f"the driven meshes name different pose variant sets ({sorted(sets)}); "
                      "expected one, for one switch", file=file, prim=str(view_space.GetPath()))
    vset = sets.pop()
    names = [n for n in pose_variant_names(targets[0].prim, vset)
             if all(n in pose_variant_names(t.prim, vset) for t in targets[1:])
             and (only is None or n in only)]
    if not names:
        raise VdError("the driven meshes have no pose variant name in common (expected one to "
                      "switch)", file=file, prim=str(view_space.GetPath()))
    root = Sdf.Path(str(root)) if root is not None else switch_root(
        view_space, [t.path for t in targets])
    if root.IsAbsoluteRootPath() or any(t.path == root for t in targets):
        raise VdError(f"the switch root {root} is a driven mesh (expected an ancestor)",
                      file=file, prim=str(root))
    with Sdf.ChangeBlock():
        spec = layer.GetPrimAtPath(root) or Sdf.CreatePrimInLayer(layer, root)
        if vset not in spec.variantSets:
            Sdf.VariantSetSpec(spec, vset)
        listed = spec.variantSetNameList
        if vset not in listed.prependedItems and vset not in listed.explicitItems:
            listed.prependedItems.append(vset)
        set_spec = spec.variantSets[vset]
        for name in names:
            if name in set_spec.variants:
                set_spec.RemoveVariant(set_spec.variants[name])
            vspec = Sdf.VariantSpec(set_spec, name).primSpec
            for t in targets:
                rel = t.path.MakeRelativePath(root)
                mesh_spec = Sdf.CreatePrimInLayer(layer, vspec.path.AppendPath(rel))
                mesh_spec.variantSelections[vset] = name
    return root, names

