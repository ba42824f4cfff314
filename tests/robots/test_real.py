from robot_embed.robots import read_urdf
from robot_embed.robots.real import JUDGED, REAL_ROBOTS, real_robot_files, robot_label


def test_every_listed_real_robot_exists_and_labels_are_unique():
    files = real_robot_files(tuple(REAL_ROBOTS))
    assert all(path.is_file() for path in files)
    labels = [robot_label(path) for path in files]
    assert len(set(labels)) == len(labels)
    assert robot_label(files[0]) == "kuka_iiwa/model"


def test_judged_robots_are_arms_hands_and_legged_ones():
    assert JUDGED == ("arm", "hand", "legged")
    for kind in ("hand", "legged"):  # several fingers or feet each (but a one-motor rig)
        files = [p for p in real_robot_files((kind,)) if p.stem != "minitaur_single_motor"]
        assert files and all(len(read_urdf(p).end_effectors) >= 2 for p in files)
