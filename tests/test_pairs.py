"""The input points of Algorithm 3.2 (vdusd.authoring.deform.pairs): PointPairs, the points file
and merging manual with proposed pairs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vdusd.authoring.deform.pairs import (
    PointPairs,
    merge_pairs,
    read_points_file,
    write_points_file,
)
from vdusd.errors import VdError


def test_points_file_round_trip(tmp_path) -> None:
    pairs = PointPairs([4, 9, 12], [[10.5, 20.25], [30.0, 40.0], [1.0, 2.0]], clamp=[7, 1],
                          image_size=(640, 480), radius=0.2,
                          source=("manual", "silhouette", "manual"))
    path = write_points_file(tmp_path / "p.json", pairs)
    back = read_points_file(path)
    assert back.indices.tolist() == [4, 9, 12]
    np.testing.assert_allclose(back.pixels, pairs.pixels)
    assert back.clamp.tolist() == [1, 7]
    assert back.image_size == (640, 480) and back.radius == 0.2
    assert back.source == pairs.source
    data = json.loads(Path(path).read_text())
    assert data["pairs"][0] == {"point": 4, "pixel": [10.5, 20.25], "source": "manual"}


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ('{"pairs": [{"point": 1.5, "pixel": [1, 2]}]}', "expected an integer"),
    ('{"pairs": [{"point": 1, "pixel": [1]}]}', "two finite numbers"),
    ('{"pairs": [{"pixel": [1, 2]}]}', "expected"),
    ('{"pairs": [], "image_size": [0, 5]}', "image_size"),
    ('{"pairs": [], "radius": -1}', "radius"),
    ('{"pairs": [], "clamp": "all"}', "clamp"),
    ("[1, 2]", "JSON object"),
])
def test_points_file_errors_name_the_file(tmp_path, content, message) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(VdError, match=message) as exc:
        read_points_file(path)
    assert "bad.json" in str(exc.value)


def test_merge_pairs_manual_wins() -> None:
    manual = PointPairs([1, 2], [[0, 0], [1, 1]], clamp=[5], radius=0.3)
    proposed = PointPairs([2, 3, 5, 6], [[9, 9], [3, 3], [5, 5], [6, 6]],
                             source=("silhouette",) * 4, image_size=(10, 10))
    m = merge_pairs(manual, proposed)
    assert m.indices.tolist() == [1, 2, 3, 6]
    np.testing.assert_allclose(m.pixels[1], [1, 1])
    assert m.clamp.tolist() == [5] and m.radius == 0.3 and m.image_size == (10, 10)
    assert m.source == ("manual", "manual", "silhouette", "silhouette")
