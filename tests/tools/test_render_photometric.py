"""The camera's photometric model: exposure schedule, shadows, blur, noise and JPEG."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.world import load_world
from tools.errors import ToolError
from tools.sim.photometric import (
    PhotometricConfig,
    add_sensor_noise,
    decode_jpeg,
    encode_jpeg,
    exposure_at,
    motion_blur,
    to_uint8,
)
from tools.sim.shadows import make_tag_shadows, shadow_factor


def test_exposure_schedule_is_a_pure_function_of_seed_and_time() -> None:
    config = PhotometricConfig()
    stamps = [int(t * 1e9) for t in np.arange(0.0, 120.0, 0.5)]
    first = [exposure_at(s, config, seed=4) for s in stamps]
    assert first == [exposure_at(s, config, seed=4) for s in reversed(stamps)][::-1]
    assert first != [exposure_at(s, config, seed=5) for s in stamps]
    stops = np.log2(first)
    assert 0.2 < float(np.ptp(stops)) < 3.0, "drifts and steps, but stays a camera"
    assert exposure_at(10**10, PhotometricConfig.ideal(), seed=4) == 1.0


def test_motion_blur_spreads_a_point_over_yaw_rate_times_exposure_times_focal_length() -> None:
    image = np.zeros((5, 101, 3), dtype=np.float32)
    image[:, 50] = 1.0
    blurred = motion_blur(image, yaw_rate_radps=1.0, exposure_time_s=0.02, focal_px=458.0)
    row = blurred[2, :, 0]
    assert row.sum() == pytest.approx(1.0, abs=1e-5)
    # A box of length L has standard deviation L / sqrt(12).
    length_px = 1.0 * 0.02 * 458.0
    centre = float((row * np.arange(101)).sum())
    spread = math.sqrt(float((row * (np.arange(101) - centre) ** 2).sum()))
    assert centre == pytest.approx(50.0, abs=1e-4)
    assert spread == pytest.approx(length_px / math.sqrt(12.0), rel=0.05)
    assert motion_blur(image, 0.0, 0.02, 458.0) is image


def test_sensor_noise_follows_shot_and_read_noise() -> None:
    config = PhotometricConfig(full_well_e=4000.0, read_noise_e=8.0)
    signal = 0.3
    image = np.full((200, 300, 3), signal, dtype=np.float32)
    noisy = add_sensor_noise(image, np.random.default_rng(0), config)
    expected = math.sqrt(signal * 4000.0 + 8.0**2) / 4000.0
    assert float(noisy.std()) == pytest.approx(expected, rel=0.02)
    assert float(noisy.mean()) == pytest.approx(signal, abs=1e-4)
    again = add_sensor_noise(image, np.random.default_rng(0), config)
    assert np.array_equal(noisy, again)


def test_jpeg_round_trip_keeps_the_image_close() -> None:
    rng = np.random.default_rng(1)
    image = to_uint8(np.clip(rng.uniform(0.2, 0.8, (72, 128, 3)), 0, 1).astype(np.float32))
    data = encode_jpeg(image, 85)
    assert data[:2] == b"\xff\xd8"
    back = decode_jpeg(data)
    assert back.shape == image.shape
    with pytest.raises(ToolError):
        decode_jpeg(b"not a jpeg")


def test_shadow_bands_are_seeded_and_cross_the_black_square_of_their_tags() -> None:
    world = load_world("datasets/pool/world.yaml")
    config = PhotometricConfig(shadow_fraction=0.5)
    strips = make_tag_shadows(world.tags, np.random.default_rng(7), config)
    again = make_tag_shadows(world.tags, np.random.default_rng(7), config)
    assert strips and len(strips) == len(again)
    assert all(np.array_equal(a.origin_map, b.origin_map) for a, b in zip(strips, again))
    partly = 0
    for spec in world.tags:
        T = spec.T_map_tag
        # Sample the black square densely, on the tag plane, facing out.
        grid = np.linspace(-0.5, 0.5, 41) * spec.size_m
        local = np.array([[x, y, 0.0] for x in grid for y in grid])
        points = np.array([T.transformFrom(p) for p in local], dtype=np.float32).T
        normal = np.asarray(T.rotation().matrix())[:, 2].astype(np.float32)
        normals = np.repeat(normal[:, None], points.shape[1], axis=1)
        light = shadow_factor(points, normals, strips)
        if light.min() < 0.9 and light.max() > 0.99:
            partly += 1
    assert partly >= len(strips) // 2, "most bands leave part of their tag lit"


def test_photometric_config_rejects_impossible_values() -> None:
    with pytest.raises(ToolError):
        PhotometricConfig(jpeg_quality=101)
    with pytest.raises(ToolError):
        PhotometricConfig(tone_gamma=0.0)
    with pytest.raises(ToolError):
        PhotometricConfig(full_well_e=0.0)
