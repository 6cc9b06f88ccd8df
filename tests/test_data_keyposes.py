import numpy as np
import pytest
from fixtures_data import trajectory

from act3d.data.keyposes import KeyposeConfig, detect_keyposes
from act3d.data.schema import DataError


def test_known_keyposes_of_synthetic_trajectory():
    grip, vel, expected = trajectory()
    out = detect_keyposes(grip, vel)
    assert out.dtype == np.int64
    # 6: pause; 7: still but in cooldown; 12: gripper closes; 20: |v| = 0.05 < 0.1; 27: still;
    # 28: second-to-last (never a velocity keypose); 29: last
    assert out.tolist() == expected.tolist() == [6, 12, 20, 27, 29]


def test_thresholds_are_configurable():
    grip, vel, _ = trajectory()
    assert detect_keyposes(grip, vel, KeyposeConfig(cooldown=0)).tolist() == [6, 7, 12, 20, 27, 29]
    assert detect_keyposes(grip, vel, KeyposeConfig(velocity_threshold=0.01)).tolist() == [6, 12, 27, 29]
    with pytest.raises(DataError, match="cooldown"):
        KeyposeConfig(cooldown=-1)


def test_still_steps_next_to_a_gripper_change_are_not_velocity_keyposes():
    T = 20
    vel = np.ones((T, 3))
    grip = np.ones(T)
    grip[10:] = 0
    vel[8:12] = 0  # steps 8, 9 (change ahead), 10 (change), 11 (change behind) are all still
    # 8: window 6..9 steady -> velocity keypose; 9: cooldown; 10: gripper change; 11: cooldown
    assert detect_keyposes(grip, vel).tolist() == [8, 10, 19]
    # without cooldown, 9 and 11 still see the change within t-2..t+1
    assert detect_keyposes(grip, vel, KeyposeConfig(cooldown=0)).tolist() == [8, 10, 19]


def test_adjacent_final_keyposes_keep_only_the_last():
    T = 15
    vel = np.ones((T, 2))
    grip = np.ones(T)
    grip[T - 2 :] = 0  # gripper closes at the second-to-last step
    assert detect_keyposes(grip, vel).tolist() == [T - 1]
    grip[5:] = 0
    assert detect_keyposes(grip, vel).tolist() == [5, T - 1]


def test_gripper_values_are_binarised_and_edge_cases():
    grip = np.array([0.98, 0.99, 0.97, 0.02, 0.01, 0.03, 0.0, 0.01])
    vel = np.ones((8, 7))
    assert detect_keyposes(grip, vel).tolist() == [3, 7]
    assert detect_keyposes(np.ones(1), np.ones((1, 7))).tolist() == []
    assert detect_keyposes(np.ones(2), np.ones((2, 7))).tolist() == [1]
    with pytest.raises(DataError, match=r"joint_velocities must be \(T, J\) with T = 5"):
        detect_keyposes(np.ones(5), np.ones((4, 7)))
