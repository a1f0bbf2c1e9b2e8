"""The bake's per-frame kernels against references built here: BakeNormals' blocked blend is
normalise(sum_p w_p n_p) (and a one-hot frame its pose's normals bit for bit, unmoved values
the authored ones), vec3f_array is FromNumpy bit for bit and its arrays stay independent
through a real .usdc file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd, Vt

from vdusd.eval import normals as nm
from vdusd.eval.vtarrays import vec3f_array
from vdusd.schema.pose_variants import BaseNormals


def _unit(rng: np.random.Generator, *shape: int) -> np.ndarray:
    v = rng.normal(size=(*shape, 3))
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), values=st.integers(1, 40), poses=st.integers(1, 6),
       frames=st.integers(1, 9), block=st.sampled_from([1, 3, 7, 1024]),
       moved_share=st.sampled_from([0.0, 0.5, 1.0]))
def test_bake_normals_blend_matches_reference(seed: int, values: int, poses: int, frames: int,
                                              block: int, moved_share: float) -> None:
    rng = np.random.default_rng(seed)
    base = _unit(rng, values)
    pose_n = _unit(rng, poses, values)
    moved = rng.random(values) < moved_share if 0 < moved_share < 1 else \
        np.full(values, moved_share == 1.0)
    pose_n[:, ~moved] = base[~moved]  # unmoved values: every pose keeps the authored normal
    w = rng.random((frames, poses)) * (rng.random((frames, poses)) < 0.7)
    w[w.sum(axis=1) == 0, 0] = 1.0
    w /= w.sum(axis=1, keepdims=True)
    if frames > 1:
        w[1] = 0.0
        w[1, poses - 1] = 1.0  # a key camera: one-hot
    old = nm.NORMALS_BLOCK
    nm.NORMALS_BLOCK = block
    try:
        bn = nm.BakeNormals.of_values(BaseNormals("normals", "vertex", base, None, "x.usda"),
                                      pose_n, moved, chunk=16)
        got = np.array(bn.blend_many(w))
    finally:
        nm.NORMALS_BLOCK = old
    acc = np.einsum("fp,pmc->fmc", w.astype(np.float32).astype(np.float64),
                    pose_n.astype(np.float64))
    norm = np.linalg.norm(acc, axis=-1, keepdims=True)
    want = np.where(norm > 1e-12, acc / np.where(norm > 0, norm, 1.0), 0.0)
    want[:, ~moved] = base[~moved]
    assert got.shape == (frames, values, 3) and got.dtype == np.float32
    ok = norm[..., 0] > 1e-3  # away from cancelling normals, where the direction is ill-posed
    np.testing.assert_allclose(got[ok], want[ok], atol=2e-6)
    assert np.array_equal(got[:, ~moved], np.broadcast_to(base[~moved], got[:, ~moved].shape))
    if frames > 1:
        assert np.array_equal(got[1], pose_n[poses - 1])


def test_vec3f_array_is_from_numpy(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    cases = [rng.normal(size=(1000, 3)).astype(np.float32), rng.normal(size=(7, 3)),
             rng.normal(size=(20, 3)).astype(np.float32)[::3], np.zeros((0, 3), np.float32),
             np.array([[np.nan, np.inf, -0.0]], np.float32)]
    arrays = [vec3f_array(c) for c in cases]
    for c, a in zip(cases, arrays, strict=True):
        ref = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(c, np.float32))
        assert len(a) == len(ref)
        assert np.asarray(a).tobytes() == np.asarray(ref).tobytes()
    # samples set from them into a crate file, reopened in a fresh stage, are the inputs
    path = tmp_path / "v.usdc"
    layer = Sdf.Layer.CreateNew(str(path))
    spec = Sdf.CreatePrimInLayer(layer, "/M")
    attr = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
    src = cases[0]
    for i in range(4):
        layer.SetTimeSample(attr.path, float(i), vec3f_array(src + np.float32(i)))
    assert layer.Save()
    del layer
    stage = Usd.Stage.Open(str(path))
    got = stage.GetPrimAtPath("/M").GetAttribute("points")
    for i in range(4):
        assert np.array_equal(np.asarray(got.Get(float(i))), src + np.float32(i))
    with pytest.raises(ValueError, match="expected"):
        vec3f_array(np.zeros((4, 2)))
