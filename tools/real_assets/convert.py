"""Convert third-party rigged humanoids to USD with Blender 5's USD exporter, as a DCC would.

This regenerates the fixtures in ``tests/fixtures/real/`` (see ``SOURCES.md`` there). It runs in
the Blender-as-a-module venv, not in the project's venv::

    python3 -m venv /work/bpyvenv && /work/bpyvenv/bin/pip install bpy      # bpy 5.0.1
    apt-get install assimp-utils assimp-testmodels minetest-data           # the sources
    /work/bpyvenv/bin/python tools/real_assets/convert.py -o tests/fixtures/real

Sources (Debian packages, installed at their usual paths; ``--root`` points at another prefix,
e.g. a folder where the ``.deb`` files were unpacked with ``dpkg-deb -x``):

* ``bcn_epileptic``: ``/usr/share/assimp/models/X/BCN_Epileptic.X`` (assimp-testmodels), a
  DirectX ``.X`` human in three skinned meshes on a 54-joint skeleton. Blender 5 reads no ``.X``
  (and no COLLADA), so Debian's ``assimp export ... -fglb2`` (assimp-utils) first turns it into a
  binary glTF, which Blender's glTF importer reads with its defaults.
* ``minetest_character``: ``/usr/share/games/minetest/games/minetest_game/mods/player_api/
  models/character.blend`` (minetest-data), the Minetest player, rigged in Blender (6 bones),
  opened as a ``.blend``.

What is done in Blender, and nothing else:

1. import (glTF importer, defaults) or open the ``.blend``;
2. delete every object that is neither a skinned mesh (a mesh with an Armature modifier) nor an
   armature: cameras, lights, the glTF importer's empties and its bone-shape icosphere; and
   unlink the scene's world (the exporter would write it as a DomeLight with an EXR beside it);
3. drop a Blender ``.001`` suffix from an object name when the plain name is free (the glTF
   importer's empties had taken the plain names ``Torso``, ``Head``, ``Legs``);
4. unlink image textures from the materials (the fixtures need no textures, and the exporter
   would otherwise write image files beside the layer);
5. ``bpy.ops.wm.usd_export`` with its defaults (Z up, metersPerUnit 1, ``/root``, normals,
   ``st`` UVs, materials, armatures as UsdSkel, no animation), or with one named change for a
   variant: ``convert_scene_units='CENTIMETERS'`` (metersPerUnit 0.01 and a scale of 100 on
   ``/root``), ``export_animation=True`` (a time-sampled SkelAnimation over the action's frames).

The armature keeps whatever pose the source leaves at the current frame: the glTF importer
leaves frame 1 of BCN_Epileptic's action applied, and Blender writes the current pose as the
Skeleton's ``restTransforms`` and the bone rest as ``bindTransforms``, so that file's rest pose
differs from its bind pose (by up to 6.3 mm), exactly as a TD's export would.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import bpy

ASSIMP_X = "usr/share/assimp/models/X/BCN_Epileptic.X"
MINETEST_BLEND = (
    "usr/share/games/minetest/games/minetest_game/mods/player_api/models/character.blend"
)


@dataclass(frozen=True)
class Fixture:
    """One output file: which source, and which exporter options differ from the defaults."""

    name: str
    source: str
    export_options: dict[str, object] = field(default_factory=dict)


FIXTURES = (
    Fixture("bcn_epileptic", "bcn"),
    Fixture("bcn_epileptic_cm", "bcn", {"convert_scene_units": "CENTIMETERS"}),
    Fixture("bcn_epileptic_anim", "bcn", {"export_animation": True}),
    Fixture("minetest_character", "minetest"),
)


def assimp_to_glb(x_file: Path, out_dir: Path) -> Path:
    """Convert a DirectX .X file to binary glTF 2 with Debian's ``assimp`` command; returns it."""
    glb = out_dir / (x_file.stem + ".glb")
    subprocess.run(["assimp", "export", str(x_file), str(glb), "-fglb2"], check=True,
                   stdout=subprocess.DEVNULL)
    return glb


def load_source(kind: str, root: Path, work: Path) -> None:
    """Reset Blender and bring in one source character (``bcn`` or ``minetest``)."""
    if kind == "bcn":
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.import_scene.gltf(filepath=str(assimp_to_glb(root / ASSIMP_X, work)))
    elif kind == "minetest":
        bpy.ops.wm.open_mainfile(filepath=str(root / MINETEST_BLEND))
    else:
        raise ValueError(f"unknown source {kind!r}")


def keep_character_only() -> None:
    """Delete what is not a skinned mesh or an armature, and the world; tidy ``.001`` names."""
    for obj in list(bpy.data.objects):
        skinned = obj.type == "MESH" and any(m.type == "ARMATURE" for m in obj.modifiers)
        if not (skinned or obj.type == "ARMATURE"):
            bpy.data.objects.remove(obj, do_unlink=True)
    bpy.context.scene.world = None
    for obj in bpy.data.objects:
        base, dot, suffix = obj.name.rpartition(".")
        if dot and suffix.isdigit() and base not in bpy.data.objects:
            obj.name = base


def drop_textures() -> None:
    """Remove image texture nodes from every material and every image datablock."""
    for mat in bpy.data.materials:
        if mat.node_tree is None:
            continue
        for node in list(mat.node_tree.nodes):
            if node.type == "TEX_IMAGE":
                mat.node_tree.nodes.remove(node)
    for img in list(bpy.data.images):
        bpy.data.images.remove(img)


def describe() -> str:
    """A one-line summary of the scene about to be exported (objects, vertices, bones)."""
    parts = []
    for obj in bpy.data.objects:
        if obj.type == "MESH":
            parts.append(f"{obj.name}: {len(obj.data.vertices)} verts")
        elif obj.type == "ARMATURE":
            parts.append(f"{obj.name}: {len(obj.data.bones)} bones")
    return "; ".join(parts)


def main(argv: list[str]) -> int:
    """Write every fixture (or those named with ``--only``) as ``OUT/NAME.usdc``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    parser.add_argument("--root", type=Path, default=Path("/"),
                        help="prefix under which the Debian packages' files are (default /)")
    parser.add_argument("--only", nargs="*", default=None, help="fixture names to write")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if shutil.which("assimp") is None:
        print("convert.py: the 'assimp' command (Debian assimp-utils) is needed", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        for fx in FIXTURES:
            if args.only and fx.name not in args.only:
                continue
            load_source(fx.source, args.root, Path(tmp))
            keep_character_only()
            drop_textures()
            out = args.out / f"{fx.name}.usdc"
            bpy.ops.wm.usd_export(filepath=str(out), **fx.export_options)
            print(f"{out}: {describe()}; options {fx.export_options or 'defaults'}; "
                  f"{out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
