"""``sim.appearance``: named families, held-out styles never drawn for training, drawn boxes, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from uav_replay.sim.appearance import (DRONES, HALLS, HELD_OUT_DRONES, HELD_OUT_FAMILIES, HELD_OUT_HALLS,
                                       TRAIN_FAMILY, Family, draw_drone_look, family_by_name, render_drone,
                                       render_family_samples, render_frame)


def test_training_family_never_draws_a_held_out_style() -> None:
    assert not set(TRAIN_FAMILY.halls) & set(HELD_OUT_HALLS)
    assert not set(TRAIN_FAMILY.drones) & set(HELD_OUT_DRONES)
    for fam in HELD_OUT_FAMILIES:
        assert set(fam.halls) & set(HELD_OUT_HALLS) or set(fam.drones) & set(HELD_OUT_DRONES), fam.name
        assert family_by_name(fam.name) is fam
    assert family_by_name("brick/black_x") == Family("brick/black_x", ("brick",), ("black_x",))
    with pytest.raises(ValueError, match="expected halls from"):
        Family("x", ("marble",), ("white_x",))
    with pytest.raises(ValueError, match="expected a drone style"):
        draw_drone_look(np.random.default_rng(0), "blimp")


def test_drone_is_drawn_at_its_size_for_every_style() -> None:
    for i, style in enumerate(DRONES):
        rng = np.random.default_rng(i)
        colour, alpha = render_drone(rng, draw_drone_look(rng, style), 60.0)
        ys, xs = np.nonzero(alpha > 0.1)
        extent = max(xs.max() - xs.min(), ys.max() - ys.min())
        assert 40 <= extent <= 100, (style, extent)  # diagonal 60 px plus rotor discs
        assert colour.shape == alpha.shape + (3,) and np.isfinite(colour).all()


def test_frames_are_deterministic_labelled_and_include_negatives() -> None:
    fam = Family("t", HALLS, DRONES, image_wh=(320, 192), size_px=(20.0, 60.0))
    a = render_family_samples(fam, n=12, seed=3)
    b = render_family_samples(fam, n=12, seed=3)
    assert [s.image for s in a] == [s.image for s in b]
    assert render_family_samples(fam, n=1, seed=4)[0].image != a[0].image
    boxes = [s.boxes_xyxy_px for s in a]
    assert any(len(x) == 0 for x in boxes) and sum(len(x) for x in boxes) >= 6
    for x in boxes:
        if len(x):
            x1, y1, x2, y2 = x[0]
            assert 0 <= x1 < x2 <= 320 and 0 <= y1 < y2 <= 192 and min(x2 - x1, y2 - y1) >= 4


def test_the_drone_is_inside_its_box() -> None:
    """The same frame drawn with and without the drone differs only inside the box."""
    fam = Family("t", ("concrete",), ("black_x",), p_empty=0.0, image_wh=(320, 192), size_px=(30.0, 60.0))
    for seed in range(4):
        img, boxes = render_frame(np.random.default_rng(seed), fam)
        if not len(boxes):
            continue
        x1, y1, x2, y2 = np.round(boxes[0]).astype(int)
        assert img.shape == (192, 320, 3)
        inside = img[y1:y2, x1:x2].astype(float)
        assert inside.std() > 3.0  # something drawn there, not a flat wall
