import json

import pytest

from asciivla.core.scene import FORMAT_VERSION, REGIMES, Scene, SceneFormatError, grid_to_px, px_to_grid
from asciivla.core.scenes import generate_scene


@pytest.mark.parametrize("regime", REGIMES)
def test_json_round_trip_is_exact(regime):
    s = generate_scene(11, regime)
    again = Scene.from_json(s.to_json())
    assert again == s
    assert again.to_json() == s.to_json()
    assert again.fingerprint() == s.fingerprint()


def test_format_version_mismatch_fails_loudly():
    d = json.loads(generate_scene(1).to_json())
    d["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(SceneFormatError, match="format_version"):
        Scene.from_dict(d)
    del d["format_version"]
    with pytest.raises(SceneFormatError):
        Scene.from_dict(d)


def test_malformed_scene_document_is_typed_error():
    d = json.loads(generate_scene(1).to_json())
    del d["gripper"]
    with pytest.raises(SceneFormatError):
        Scene.from_dict(d)


def test_grid_mapping_is_cell_centre():
    assert grid_to_px(0, 0) == (5.0, 5.0)
    assert grid_to_px(191, 107) == (1915.0, 1075.0)
    for gx, gy in [(0, 0), (17, 99), (191, 107)]:
        assert px_to_grid(*grid_to_px(gx, gy)) == (gx, gy)


def test_entities_follow_the_paper():
    s = generate_scene(5, "complex")
    assert s.gripper.radius > max(o.radius for o in s.objects)  # the gripper is large, objects smaller
    assert all(o.color in ("red", "green", "blue") for o in s.objects + s.targets)
    assert {o.kind for o in s.obstacles} <= {"rect", "circle", "ellipse", "arc"}
    assert all(0 < t.thickness < t.size for t in s.targets)
