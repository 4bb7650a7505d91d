import numpy as np

from gaitcast.models import quat
from gaitcast.models.motion.skeleton import Motion, Skeleton


def two_joint_chain() -> Skeleton:
    return Skeleton(
        names=("root", "elbow"),
        parents=np.array([-1, 0]),
        offsets=np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
        channels=(("Zrotation",), ("Zrotation",)),
        end_parents=np.array([1]),
        end_offsets=np.array([[1.0, 0.0, 0.0]]),
    )


def test_fk_two_joint_chain_known_answer():
    sk = two_joint_chain()
    z = np.array([0.0, 0.0, 1.0])
    # Root turned 90 deg about Z, elbow a further 90: elbow at (0, 1, 0), facing -X.
    rot = np.stack([quat.from_axis_angle(z, np.pi / 2), quat.from_axis_angle(z, np.pi / 2)])[None]
    trans = sk.offsets[None].copy()
    rot_g, pos_g = sk.forward_kinematics(rot, trans)
    np.testing.assert_allclose(pos_g[0, 1], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(quat.rotate(rot_g[0, 1], np.array([1.0, 0, 0])), [-1.0, 0, 0], atol=1e-12)
    # The end site (1 m further along the elbow's X) is at (-1, 1, 0).
    tip = pos_g[0, 1] + quat.rotate(rot_g[0, 1], sk.end_offsets[0])
    np.testing.assert_allclose(tip, [-1.0, 1.0, 0.0], atol=1e-12)


def test_fk_vectorised_over_frames_matches_frame_by_frame():
    sk = two_joint_chain()
    angles = np.linspace(0, np.pi, 7)
    z = np.array([0.0, 0.0, 1.0])
    rot = np.stack([quat.from_axis_angle(z, angles), quat.from_axis_angle(z, -2 * angles)], axis=1)
    trans = np.broadcast_to(sk.offsets, (7, 2, 3)).copy()
    _, pos_all = sk.forward_kinematics(rot, trans)
    for f in range(7):
        _, pos_one = sk.forward_kinematics(rot[f : f + 1], trans[f : f + 1])
        np.testing.assert_allclose(pos_all[f], pos_one[0], atol=1e-12)
    np.testing.assert_allclose(pos_all[:, 1], np.stack([np.cos(angles), np.sin(angles), 0 * angles], axis=1), atol=1e-12)


def test_resample_halves_rate_and_interpolates():
    sk = two_joint_chain()
    n = 61
    angles = np.linspace(0, 1.0, n)
    rot = np.stack([quat.from_axis_angle(np.array([0, 0, 1.0]), angles), quat.identity((n,))], axis=1)
    trans = np.broadcast_to(sk.offsets, (n, 2, 3)).copy()
    trans[:, 0, 0] = np.linspace(0, 2.0, n)
    m = Motion(sk, rot, trans, 1 / 60)
    r = m.resample(30.0)
    assert r.num_frames == 31 and abs(r.frame_time - 1 / 30) < 1e-12
    np.testing.assert_allclose(r.translations[:, 0, 0], np.linspace(0, 2.0, 31), atol=1e-12)
    r120 = m.resample(120.0)
    np.testing.assert_allclose(np.linalg.norm(quat.log(r120.rotations[:, 0]), axis=1), np.linspace(0, 1.0, 121), atol=1e-9)
