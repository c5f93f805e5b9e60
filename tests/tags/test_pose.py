"""Batched IPPE post-processing: rotation vectors become the rotations gtsam would give."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from tags.pose import _rodrigues


def test_rotation_vectors_exponentiate_as_gtsam_expmap_does() -> None:
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, math.pi, 290),
                             [0.0, 1e-14, 1e-9, 1e-6, 1e-3, math.pi - 1e-6, math.pi, 0.5, 2.0,
                              3.0]])
    rvecs = axes * angles[:, None]
    expected = np.array([gtsam.Rot3.Expmap(r).matrix() for r in rvecs])
    assert np.max(np.abs(_rodrigues(rvecs) - expected)) < 1e-12


def test_tiny_rotation_vectors_keep_their_first_order_rotation() -> None:
    # Below the series cut-off R = I + [r]x: the off-diagonal terms must be r itself,
    # which an absolute tolerance on R cannot see at |r| ~ 1e-14.
    r = np.array([[3e-15, -4e-15, 1e-14], [1e-13, 0.0, 0.0]])
    off = _rodrigues(r) - np.eye(3)
    np.testing.assert_allclose(off[:, 2, 1], r[:, 0], rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(off[:, 0, 2], r[:, 1], rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(off[:, 1, 0], r[:, 2], rtol=1e-9, atol=0.0)
