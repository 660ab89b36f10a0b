"""Robot presets, each traced to the part of the paper it comes from.

* :func:`paper_3r` -- the 3R mobile manipulator of Section V.
* :func:`rpr` -- a revolute-prismatic-revolute arm (the prismatic joint of
  Fig. 4, behind a revolute first joint as Assumption 1 requires).
* :func:`dual_arm` -- the dual-arm robot of Fig. 2.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from mobman.envs.robot import Joint, Platform, RobotDescription, format_value

TWO_THIRDS_PI = 2.0 * math.pi / 3.0


def paper_3r(link_length: float = 0.5) -> RobotDescription:
    """The 3R arm of Section V on a unicycle.

    From the paper: three revolute joints, ``-2pi/3 <= q2, q3 <= 2pi/3``, ``q1``
    free, ``q* = (0.8, 1.5, 0.5)``.  Not given by the paper: the link lengths.
    We take 0.5 m each: with these ``||J^dagger(q*)|| = 2.37 < rho' = 4``, and in
    the Section V example (set-point 2.83 m away) the hybrid controller's mode e
    first reaches ``rho'`` at t = 2.05 s, the nearer of the lengths we measured
    to the paper's 1.2 s (0.6 m links: 2.65 s).  The paper's time also depends
    on the gain of its e-law, which it does not give: an unsaturated
    pseudo-inverse law of unit gain gets there at 0.61 s (0.84 s for 0.6 m).
    The first joint sits at the axle midpoint (``d = 0``), the case drawn in
    the paper's Figs. 5 and 6.
    """
    lower, upper = -TWO_THIRDS_PI, TWO_THIRDS_PI
    return RobotDescription(
        joints=(
            Joint("revolute", link_length, name="q1", mass=1.0),
            Joint("revolute", link_length, name="q2", mass=1.0, lower=lower, upper=upper),
            Joint("revolute", link_length, name="q3", mass=1.0, lower=lower, upper=upper),
        ),
        q_star=(0.8, 1.5, 0.5),
        axle_offset=0.0,
        name="paper_3r",
    )


def rpr() -> RobotDescription:
    """Revolute / prismatic / revolute arm with its first joint off the axle midpoint.

    Fig. 4 of the paper shows a PR manipulator to illustrate a large
    ``||J^dagger||``; Assumption 1 needs a revolute first joint, so a revolute
    base joint carries the prismatic joint (stroke 0-0.5 m) and a revolute
    wrist (``|q3| <= 2pi/3``).  The first joint sits 0.1 m left of the axle
    midpoint (``d = 0.1``), exercising the ``p_jm = d R e2`` case of Mode p.
    """
    return RobotDescription(
        joints=(
            Joint("revolute", 0.3, name="q1", mass=1.0),
            Joint("prismatic", 0.3, lower=0.0, upper=0.5, max_velocity=0.5, name="q2", mass=1.0),
            Joint("revolute", 0.4, lower=-TWO_THIRDS_PI, upper=TWO_THIRDS_PI, name="q3", mass=0.5),
        ),
        q_star=(0.6, 0.25, 1.2),
        axle_offset=0.1,
        name="rpr",
    )


def dual_arm(shoulder_half_width: float = 0.2) -> RobotDescription:
    """The dual-arm mobile manipulator of Fig. 2.

    A torso joint ``q1`` on the axle line (its midpoint, ``d = 0``) carries two
    2R arms mounted at ``(0.2, +-shoulder_half_width)`` in the torso frame; every
    arm joint is limited to ``|q_i| <= pi/2`` as in the figure's caption.  The
    operational point is the midpoint of the two hands -- the centre of an
    object held between them (the grasp is taken as compliant, so the two
    hands' distance is not constrained).  Joint order: torso, left shoulder,
    left elbow, right shoulder, right elbow.
    """
    lower, upper = -math.pi / 2.0, math.pi / 2.0
    w = float(shoulder_half_width)
    return RobotDescription(
        joints=(
            Joint("revolute", 0.2, name="torso", mass=2.0),
            Joint("revolute", 0.4, parent=0, mount=(0.2, w), name="left shoulder", lower=lower, upper=upper),
            Joint("revolute", 0.35, parent=1, name="left elbow", lower=lower, upper=upper),
            Joint("revolute", 0.4, parent=0, mount=(0.2, -w), name="right shoulder", lower=lower, upper=upper),
            Joint("revolute", 0.35, parent=3, name="right elbow", lower=lower, upper=upper),
        ),
        q_star=(0.6, 1.0, 0.2, -1.0, -0.2),
        tips=((2, 0.5), (4, 0.5)),
        platform=Platform(length=0.7, width=0.5, mass=15.0),
        name="dual_arm",
    )


PRESETS: dict[str, Callable[[], RobotDescription]] = {"paper_3r": paper_3r, "rpr": rpr, "dual_arm": dual_arm}


def get_robot(robot) -> RobotDescription:
    """The description a ``robot=`` argument names.

    Parameters
    ----------
    robot:
        A preset name (:data:`PRESETS`), a :class:`RobotDescription`, its dict
        form (:meth:`RobotDescription.to_dict`, what ``EnvSpec.to_json`` writes),
        or the path of a ``.yml`` / ``.yaml`` / ``.json`` file holding that
        dict (:func:`mobman.envs.robot_file.load_robot`).

    Raises
    ------
    ValueError
        For anything else, or a dict or file the description refuses, naming it.
    """
    if isinstance(robot, RobotDescription):
        return robot
    if isinstance(robot, str) and robot in PRESETS:
        return PRESETS[robot]()
    if isinstance(robot, Mapping):
        return RobotDescription.from_dict(robot)
    from mobman.envs.robot_file import SUFFIXES, is_robot_file, load_robot

    if is_robot_file(robot):
        return load_robot(robot)
    raise ValueError(
        f"robot must be a RobotDescription, its dict form, a {'/'.join(SUFFIXES)} file or one of "
        f"{sorted(PRESETS)}, got {format_value(robot)}"
    )
