"""Root release thresholds keyed through the range: read at every control step, validated on the way in."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sim_fixtures import clip_capture, sim

from stunt_double.sim import pipeline
from stunt_double.sim.errors import InvalidSetting
from stunt_double.sim.release import ReleaseThresholds
from stunt_double.sim.schedule import Impulse, StrengthSchedule


def test_thresholds_at_a_step():
    fixed = ReleaseThresholds("AUTO", 350.0, 0.3, math.radians(35))
    assert fixed.at(7) == (350.0, 0.3, math.radians(35))
    keyed = ReleaseThresholds("AUTO", 350.0, 0.3, 0.6, keyed=((1.0, 2.0, 3.0), (4.0, 5.0, 6.0)))
    assert keyed.at(0) == (1.0, 2.0, 3.0)
    assert keyed.at(1) == (4.0, 5.0, 6.0)
    assert keyed.at(9) == (4.0, 5.0, 6.0)  # past the range: the last step's


@pytest.mark.parametrize("release, words", [(np.ones((5, 2)), "shape"), (np.full((11, 3), -1.0), ">= 0"),
                                            (np.full((11, 3), np.nan), "finite")])
def test_bad_keyed_thresholds_are_refused(release, words):
    schedule = StrengthSchedule(np.ones(11), np.ones(11), np.ones((11, 6)), release=release)
    with pytest.raises(InvalidSetting, match=words):
        schedule.check(10)


@pytest.mark.parametrize("tough_at_hit", [True, False])
def test_a_shove_releases_where_the_key_says(tough_at_hit):
    cap = clip_capture("walk", "unity", duration=3.0)
    probe = pipeline.prepare(*cap.args(), sim.SimSettings())
    K = probe.ref.steps
    frames = probe.ref.frame_of_step(np.arange(K + 1))
    hit = float(cap.frame_start + 30)
    tough = frames >= hit - 10 if tough_at_hit else frames < hit - 10
    release = np.column_stack([np.where(tough, 100.0, 0.5), np.full(K + 1, 0.3), np.full(K + 1, 35.0)])
    schedule = StrengthSchedule(np.ones(K + 1), np.ones(K + 1), np.ones((K + 1, 6)), release=release)
    events = (Impulse(hit, probe.h.skeleton.names[0], (150.0, 0.0, 0.0)),)
    run = pipeline.simulate(*cap.args(), sim.SimSettings(), schedule=schedule, impulses=events)
    by_impulse = [r for r in run.result.releases if "impulse" in r[2]]
    print(f"keyed {'tough' if tough_at_hit else 'soft'} at the hit: {run.result.releases}")
    assert bool(by_impulse) != tough_at_hit


def test_outside_support_of_the_feet():
    from stunt_double.sim.stance import outside_support
    sole = [(0.0, 0.0), (0.25, 0.0), (0.0, 0.3), (0.25, 0.3)]  # two feet, heel and toe each
    assert outside_support((0.1, 0.15), sole) == 0.0
    assert outside_support((0.1, 0.5), sole) == pytest.approx(0.2)
    assert outside_support((-0.3, -0.4), sole) == pytest.approx(0.5)
    assert outside_support((0.1, 0.2), [(0.0, 0.0), (0.0, 0.2)]) == pytest.approx(0.1)  # one foot: its line
    assert outside_support((0.3, 0.4), [(0.0, 0.0)]) == pytest.approx(0.5)
    assert outside_support((0.0, 0.0), []) == math.inf


def test_unperturbed_walks_keep_the_centre_of_mass_over_the_feet():
    """A walk leans out of its support by a fraction of a stride: the double as much as the capture, so
    the lost-footing release stays quiet (its bar is COM_OUTSIDE beyond the capture's own lean)."""
    from stunt_double.sim import simulation
    for motion in ("walk", "run"):
        cap = clip_capture(motion, "unity", duration=4.0)
        run = pipeline.simulate(*cap.args(), sim.SimSettings())
        print(f"{motion}: releases {run.result.releases}")
        assert not any("centre of mass" in r[2] for r in run.result.releases)
    assert simulation.COM_OUTSIDE >= 0.1


def test_support_distances_at_once_match_one_at_a_time():
    from stunt_double.sim.stance import outside_support, outside_support_many
    rng = np.random.default_rng(3)
    K, F = 400, 4
    feet = rng.uniform(-0.3, 0.3, size=(K, F, 2))
    points = rng.uniform(-0.35, 0.35, size=(K, 2))
    down = rng.random((K, F)) < 0.85
    down[np.arange(K), rng.integers(0, F, K)] = True
    many = outside_support_many(points, feet, down)
    one = np.array([outside_support(points[k], feet[k][down[k]]) for k in range(K)])
    assert (many == 0.0).sum() > 20 and (many > 0.0).sum() > 100  # both sides of the hull are tried
    np.testing.assert_allclose(many, one, atol=1e-12)
