import numpy as np

from gaitcast.models.learning.contacts import POINTS, foot_contacts


def test_standing_still_is_all_contact(rest_motion):
    c = foot_contacts(rest_motion)
    for name in POINTS:
        assert c.contacts[name].all(), name


def test_lifted_moving_foot_is_not_in_contact(motion_factory):
    n = 60
    t = np.arange(n) / 30.0
    # The whole body rises 0.3 m and falls back: feet off the floor in the middle.
    hips = np.stack((np.zeros(n), 0.9 + 0.3 * np.sin(np.pi * t / t[-1]), np.zeros(n)), axis=1)
    c = foot_contacts(motion_factory(n, 30.0, hips_position=hips))
    assert c.contacts["left_heel"][0] and not c.contacts["left_heel"][n // 2]
    assert c.heights["right_toe"][n // 2] > 0.25


def test_real_run_has_flight_and_no_double_support(fixtures):
    from gaitcast.models.motion.bvh import read_bvh

    c = foot_contacts(read_bvh(fixtures / "bandai_run.bvh"))
    right = c.contacts["right_heel"] | c.contacts["right_toe"]
    left = c.contacts["left_heel"] | c.contacts["left_toe"]
    assert right.any() and left.any()
    assert (~right & ~left).any(), "running has flight phases"
    assert not (right & left).any(), "running has no double support"
