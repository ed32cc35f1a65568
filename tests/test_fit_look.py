"""The room's look from the frames (avsim.fit.look): a surface's detail, and the bare-surface pixels it is read on."""

from __future__ import annotations

import numpy as np

from avsim.fit import look


def _image(rng, level=120.0, noise=0.6):
    """A 90 x 160 grey image: the floor (label 0) below row 45, the walls (label 1) above, the sensor's noise."""
    img = np.full((90, 160, 3), level, np.float32) + rng.normal(0, noise, (90, 160, 1)).astype(np.float32)
    labels = np.where(np.arange(90)[:, None] >= 45, 0, 1) * np.ones((1, 160), int)
    return img, labels


def test_a_checker_shows_its_contrast_as_detail_and_a_flat_surface_only_its_noise():
    """A floor of 20-px checker tiles ±7.5 % about its level against a flat one with the same noise: the
    detail (the image less its 2-px blur, over the level) of the flat floor is the noise's share of the level,
    less what the blur keeps (0.6 / 120 x ~0.95), and the checker's lies well above it (its edges)."""
    rng = np.random.default_rng(1)
    flat, labels = _image(rng)
    checker = flat.copy()
    y, x = np.mgrid[45:90, 0:160]
    checker[45:] *= (1 + 0.075 * np.where(((y // 20) + (x // 20)) % 2 == 0, 1, -1))[..., None]
    keep = np.ones(labels.shape, bool)
    d_flat = look.surface_detail(flat, labels, keep)["floor"]
    d_checker = look.surface_detail(checker, labels, keep)["floor"]
    assert 0.8 * 0.6 / 120 < d_flat < 0.6 / 120
    assert d_checker > 5 * d_flat
    assert look.surface_detail(flat, labels, keep)["ceiling"] is None  # no pixel of it


def test_the_bare_surface_leaves_out_a_door_and_its_edge():
    """A flat render with a darker 'door' on the wall: plain() keeps the wall's and floor's noise-only pixels
    and leaves out the door's edge and the pixels within 2 px of it (the door's inside is flat again and
    stays), so the door does not count as the wall's texture."""
    rng = np.random.default_rng(2)
    img, labels = _image(rng)
    img[10:40, 60:80] = 60.0 + rng.normal(0, 0.6, (30, 20, 1)).astype(np.float32)
    keep = look.plain(img, labels)
    assert not keep[10:40, 58:62].any() and not keep[8:12, 60:80].any()  # the edges, grown
    assert keep[20:30, 66:74].all()  # the door's flat inside
    # the bare wall and floor (a noise pixel past 3 sigma, 0.27 % of them, takes its 5 x 5 square along: ~6 %)
    assert keep[15:35, 0:50].mean() > 0.9 and keep[60:80].mean() > 0.9
    d = look.surface_detail(img, labels, keep)["walls"]
    assert d < 0.6 / 120 * 1.2
