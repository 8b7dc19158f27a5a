"""The attribution aggregated over a validation grid, and its report section."""

from __future__ import annotations

import numpy as np

from pipeline.explain import grid as eg
from pipeline.validation.sampling import InputSpace, grid_observations
from schemas.validate_settings import Grid, GridAxis
from tests.pipeline import validate_policies as vp


def test_grid_attribution_credits_the_features_the_policy_reads(lime, tmp_path):
    spec = lime.observation_spec
    wheels = [w.name for w in lime.reaction_wheels]
    grid = Grid(x=GridAxis(feature="wheel_saturation", points=6),
                y=GridAxis(feature="battery_charge", points=6))
    bg = vp.synthetic_backgrounds(spec)
    obs, _, _, _ = grid_observations(InputSpace(spec, wheels), grid, bg, 2, seed=5)
    out = eg.grid_attribution(vp.battery_only_policy(spec), spec, lime.action_spec.names, obs,
                              grid=grid.name, wheel_names=wheels)
    assert out["states"] == 72 and set(out["by_action"]) == {"drift", "charge"}
    battery = out["features"].index("battery %")
    for name, item in out["by_action"].items():
        mean = np.array(item["mean"])
        assert np.argmax(np.abs(mean)) == battery, (name, mean)
        assert np.allclose(np.delete(mean, battery), 0.0, atol=1e-9)
    assert out["by_action"]["charge"]["mean"][battery] > 0.3
    assert out["max_completeness_gap"] < 1e-3
    png = eg.render(out, tmp_path / "g_attribution.png", "lime")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out["figure"] = png.name
    text = "\n".join(eg.markdown_section({"attribution": [out]}))
    assert "## Attribution" in text and "| charge | " in text and "battery %" in text
    assert "g_attribution.png" in text
    assert eg.markdown_section({}) == []
