"""Grid <-> workspace metres, and fitted 2-D transforms (workspace -> robot base, parallax)."""

from __future__ import annotations

import numpy as np
import pytest

from asciivla.real.transform import (
    Transform2D,
    TransformError,
    grid_to_workspace,
    in_grid,
    load_pairs_csv,
    workspace_to_grid,
)


def test_grid_maps_onto_144_by_81_cm():
    assert grid_to_workspace(0, 0) == pytest.approx((0.00375, 0.00375))
    assert grid_to_workspace(191, 107) == pytest.approx((1.44 - 0.00375, 0.81 - 0.00375))
    for g in [(0, 0), (17, 93), (191, 107)]:
        assert workspace_to_grid(*grid_to_workspace(*g)) == g
    assert in_grid(0, 0) and not in_grid(192, 0) and not in_grid(1, 1, margin=2)


def test_fit_recovers_a_base_frame_with_rms():
    rng = np.random.default_rng(0)
    theta = np.radians(90.0)  # robot base rotated against the table, offset 0.4 m
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    ws = rng.uniform([0, 0], [1.44, 0.81], (12, 2))
    base = ws @ R.T + [0.4, -0.7]
    noisy = base + rng.normal(0, 0.001, base.shape)
    t = Transform2D.fit(ws, noisy, "affine")
    assert 0.0003 < t.rms < 0.002
    assert np.abs(t.apply(ws) - base).max() < 0.004
    assert t.apply([0.0, 0.0]) == pytest.approx([0.4, -0.7], abs=0.003)
    h = Transform2D.fit(ws, base, "homography")
    assert h.rms < 1e-6
    assert h.local_scale((0.5, 0.5)) == pytest.approx(1.0, abs=1e-4)


def test_fit_errors_and_file_round_trip(tmp_path):
    with pytest.raises(TransformError, match="at least 3"):
        Transform2D.fit([[0, 0], [1, 1]], [[0, 0], [1, 1]])
    with pytest.raises(TransformError, match="collinear"):
        Transform2D.fit([[0, 0], [1, 1], [2, 2]], [[0, 0], [1, 1], [2, 2]])
    t = Transform2D.fit([[0, 0], [1, 0], [0, 1], [1, 1]], [[1, 2], [3, 2], [1, 5], [3, 5]])
    t.save(tmp_path / "t.json")
    back = Transform2D.load(tmp_path / "t.json")
    assert np.allclose(back.matrix, t.matrix) and back.kind == "affine"
    (tmp_path / "bad.json").write_text('{"format_version": 9}')
    with pytest.raises(TransformError, match="format_version"):
        Transform2D.load(tmp_path / "bad.json")


def test_calibrate_robot_cli(tmp_path, capsys):
    from asciivla.real.cli import calibrate_main

    csv = tmp_path / "pairs.csv"
    ws = np.array([[0, 0], [1.44, 0], [1.44, 0.81], [0, 0.81], [0.7, 0.4]])
    rows = ["src_x,src_y,dst_x,dst_y"] + [f"{x},{y},{x + 0.2},{-y}" for x, y in ws]
    csv.write_text("\n".join(rows) + "\n")
    assert load_pairs_csv(csv)[0].shape == (5, 2)
    out = tmp_path / "to_base.json"
    assert calibrate_main(["robot", str(csv), "--out", str(out), "--kind", "affine"]) == 0
    assert "RMS residual" in capsys.readouterr().out
    assert Transform2D.load(out).apply([1.0, 0.5]) == pytest.approx([1.2, -0.5])
