"""Regenerate plugInfo/generatedSchema.usda and plugInfo/plugInfo.json from plugInfo/schema.usda.

Runs OpenUSD's own usdGenSchema (shipped with usd-core as pxr/Usd/usdGenSchema.py; needs jinja2)
in a fresh process, so the schema registry it builds is not the caller's.

    python -m vdusd.schema.generate           # write the two files
    python -m vdusd.schema.generate --check   # exit 1 when they differ from schema.usda
"""

from __future__ import annotations

import argparse
import difflib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

GENERATED = ("generatedSchema.usda", "plugInfo.json")
_PLACEHOLDERS = {
    '"@PLUG_INFO_LIBRARY_PATH@"': '""',
    '"@PLUG_INFO_RESOURCE_PATH@"': '"."',
    '"@PLUG_INFO_ROOT@"': '"."',
}


def _usd_gen_schema() -> Path:
    import pxr

    path = Path(pxr.__file__).resolve().parent / "Usd" / "usdGenSchema.py"
    if not path.is_file():
        raise RuntimeError(f"usdGenSchema.py not found beside pxr.Usd at {path}")
    return path


def generate(plugin_dir: Path) -> dict[str, str]:
    """Run usdGenSchema on `plugin_dir/schema.usda`; return {file name: text} of the outputs."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
        proc = subprocess.run(
            [sys.executable, str(_usd_gen_schema()), "-q", str(plugin_dir / "schema.usda"), tmp],
            capture_output=True, text=True, env=env, cwd=tmp, check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"usdGenSchema failed:\n{proc.stdout}\n{proc.stderr}")
        out = {}
        for name in GENERATED:
            text = (Path(tmp) / name).read_text()
            for old, new in _PLACEHOLDERS.items():
                text = text.replace(old, new)
            out[name] = text
    out["generatedSchema.usda"] = _full_docs(out["generatedSchema.usda"],
                                             plugin_dir / "schema.usda")
    return out


def _full_docs(generated: str, schema: Path) -> str:
    """usdGenSchema keeps only the first sentence of each doc (as customData userDocBrief), which
    is all usdview and the schema registry show; put the whole doc of every class and property
    of schema.usda there instead, whitespace folded, so TDs see what each token means."""
    from pxr import Sdf

    src = Sdf.Layer.FindOrOpen(str(schema))
    gen = Sdf.Layer.CreateAnonymous(".usda")
    gen.ImportFromString(generated)
    for prim in gen.rootPrims:
        src_prim = src.GetPrimAtPath(prim.path)
        if src_prim is None:
            continue
        if src_prim.documentation:
            data = dict(prim.customData)
            data["userDocBrief"] = " ".join(src_prim.documentation.split())
            prim.customData = data
        for prop in prim.properties:
            src_prop = src_prim.properties.get(prop.name)
            if src_prop is not None and src_prop.documentation:
                data = dict(prop.customData)
                data["userDocBrief"] = " ".join(src_prop.documentation.split())
                prop.customData = data
    return gen.ExportToString()


def check(plugin_dir: Path) -> list[str]:
    """Return unified diffs (empty when the committed files match what schema.usda generates)."""
    diffs = []
    for name, text in generate(plugin_dir).items():
        current = (plugin_dir / name).read_text() if (plugin_dir / name).exists() else ""
        if current != text:
            diffs.append("".join(difflib.unified_diff(
                current.splitlines(True), text.splitlines(True),
                f"committed/{name}", f"generated/{name}")))
    return diffs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    parser.add_argument("--plugin-dir", type=Path,
                        default=Path(__file__).resolve().parents[2] / "plugInfo")
    args = parser.parse_args(argv)
    if args.check:
        diffs = check(args.plugin_dir)
        for d in diffs:
            sys.stdout.write(d)
        return 1 if diffs else 0
    for name, text in generate(args.plugin_dir).items():
        (args.plugin_dir / name).write_text(text)
        print(f"wrote {args.plugin_dir / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
