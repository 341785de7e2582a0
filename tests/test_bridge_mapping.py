"""Rate-control mapping and force law: dead zone, saturation, direction of force."""

import itertools
import math

import pytest

from bridge.mapping import (
    MappingParams,
    apply_dead_zone,
    axes_to_command,
    centring_force,
    command_to_axes,
    guidance_force,
    saturate,
)
from bridge.protocol import DEFAULT_CONFIG

P = MappingParams()


def test_dead_zone_is_zero_inside_and_continuous_at_the_edge() -> None:
    assert apply_dead_zone(0.0, 0.05) == 0.0
    assert apply_dead_zone(0.049, 0.05) == 0.0
    assert apply_dead_zone(-0.05, 0.05) == 0.0
    assert apply_dead_zone(0.0501, 0.05) == pytest.approx(0.0001 / 0.95)
    assert apply_dead_zone(1.0, 0.05) == 1.0
    assert apply_dead_zone(-1.0, 0.05) == -1.0
    assert apply_dead_zone(2.0, 0.05) == 1.0
    # Monotonic over the whole axis.
    xs = [i / 100 for i in range(-100, 101)]
    ys = [apply_dead_zone(x, 0.05) for x in xs]
    assert all(b >= a for a, b in itertools.pairwise(ys))


def test_rate_control_uses_the_speed_limits() -> None:
    assert axes_to_command((0.03, -0.04, 0.9), P, DEFAULT_CONFIG) == (0.0, 0.0)
    v, w = axes_to_command((1.0, 1.0, 0.0), P, DEFAULT_CONFIG)
    assert (v, w) == (DEFAULT_CONFIG.v_max_mps, DEFAULT_CONFIG.omega_max_radps)
    v, w = axes_to_command((-1.0, -1.0, 0.0), P, DEFAULT_CONFIG)
    assert v == -DEFAULT_CONFIG.v_reverse_mps
    assert w == -DEFAULT_CONFIG.omega_max_radps
    # Left (positive lateral) turns left (positive omega).
    assert axes_to_command((0.0, 0.5, 0.0), P, DEFAULT_CONFIG)[1] > 0.0


def test_inverse_mapping_round_trips() -> None:
    for v, w in [(0.5, 0.3), (-0.2, -1.0), (1.0, 0.0), (0.0, 1.5)]:
        axes = command_to_axes(v, w, P, DEFAULT_CONFIG)
        got = axes_to_command((*axes, 0.0), P, DEFAULT_CONFIG)
        assert got == pytest.approx((v, w))


def test_force_points_from_the_operator_towards_v_opt() -> None:
    # v_opt faster and more to the left than the operator: push forward and left.
    fx, fy = guidance_force(0.2, 0.0, 0.6, 0.5, DEFAULT_CONFIG)
    assert fx > 0.0 and fy > 0.0
    assert fx == pytest.approx(DEFAULT_CONFIG.kp_v_n_per_mps * 0.4)
    assert fy == pytest.approx(DEFAULT_CONFIG.kp_omega_n_per_radps * 0.5)
    # Slower and to the right: pull back and right.
    fx, fy = guidance_force(0.8, 0.2, 0.1, -0.4, DEFAULT_CONFIG)
    assert fx < 0.0 and fy < 0.0
    # Agreement: no force.
    assert guidance_force(0.3, 0.1, 0.3, 0.1, DEFAULT_CONFIG) == (0.0, 0.0)


def test_saturation_scales_the_vector_and_keeps_its_direction() -> None:
    fx, fy = saturate(6.0, 8.0, 3.5)
    assert math.hypot(fx, fy) == pytest.approx(3.5)
    assert fy / fx == pytest.approx(8.0 / 6.0)
    assert saturate(1.0, -1.0, 3.5) == (1.0, -1.0)
    assert saturate(math.nan, 1.0, 3.5) == (0.0, 0.0)
    assert saturate(math.inf, 1.0, 3.5) == (0.0, 0.0)
    assert saturate(1.0, 1.0, 0.0) == (0.0, 0.0)


def test_centring_spring_pulls_back_and_is_weak() -> None:
    fx, fy = centring_force((0.8, -0.5, 0.0), P)
    assert fx < 0.0 and fy > 0.0
    assert math.hypot(*centring_force((1.0, 1.0, 0.0), P)) < 1.0
