"""The demo scene's recipe and ``SynthConfig.supersample`` (nerfels/data/demo.py).

The session's ``demo_scene_copy`` fixture renders the shipped recipe with ``ensure_scene``,
which refuses a scene whose content digest differs from the recipe's: passing it at all
means ``supersample = 1`` renders the demo room's images bit for bit as the code that wrote
the recipe did."""

from __future__ import annotations

import json

from nerfels.data.demo import ensure_scene, load_assets


def test_the_recipe_is_point_sampled_and_reproduced(demo_scene_copy, tmp_path):
    assets = load_assets()
    assert assets.synth.supersample == 1
    folder = demo_scene_copy(tmp_path / "scene")
    info = json.loads((folder / "scene.json").read_text())
    assert info["supersample"] == 1 and info["config"]["supersample"] == 1
    assert ensure_scene(assets, folder, progress=False) == (folder, True)


def test_a_scene_json_from_before_supersample_is_reused(demo_scene_copy, tmp_path):
    """A demo scene written before the field existed (its config has no ``supersample``)
    is the same point-sampled scene: reused, not rendered again."""
    folder = demo_scene_copy(tmp_path / "old")
    path = folder / "scene.json"
    info = json.loads(path.read_text())
    del info["config"]["supersample"], info["supersample"], info["colour_filter"]
    path.write_text(json.dumps(info))
    before = path.read_bytes()
    assert ensure_scene(load_assets(), folder, progress=False) == (folder, True)
    assert path.read_bytes() == before, "reused means left as it was"
