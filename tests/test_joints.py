from mugcli import joints


def test_order_and_names():
    assert joints.NUM_JOINTS == 19
    assert joints.JOINT_NAMES[:17] == joints.COCO17_NAMES
    assert joints.JOINT_NAMES[joints.ROOT] == "pelvis" and joints.ROOT == 17
    assert joints.JOINT_NAMES[joints.NECK] == "neck" and joints.NECK == 18


def test_tree_is_rooted_at_pelvis():
    assert joints.PARENTS.count(-1) == 1 and joints.PARENTS[joints.ROOT] == -1
    for j in range(joints.NUM_JOINTS):  # every joint reaches the root
        seen = 0
        while j != joints.ROOT:
            j = joints.PARENTS[j]
            seen += 1
            assert seen < 19


def test_flip_is_an_involution_that_swaps_sides():
    f = joints.FLIP_INDEX
    assert all(f[f[j]] == j for j in range(19))
    assert joints.JOINT_NAMES[f[joints.JOINT_INDEX["left_wrist"]]] == "right_wrist"
    assert f[joints.ROOT] == joints.ROOT


def test_pelvis_and_neck_are_midpoints(two_people):
    xy, score = two_people
    assert xy.shape == (2, 19, 2) and score.shape == (2, 19)
    assert tuple(xy[0, joints.ROOT]) == (320.0, 260.0)
    assert tuple(xy[0, joints.NECK]) == (320.0, 140.0)
