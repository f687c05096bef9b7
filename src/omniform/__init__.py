"""omniform: vision-based localization and control of leader-follower formations.

Implements Mariottini et al., "Vision-Based Localization for Leader-Follower
Formation Control", IEEE Trans. Robotics 25(6), 2009.

The package is laid out like the paper's block diagram::

    models (world, eq. 1; leader-follower polar model, eq. 2)
      -> sensing (view angles, eq. 3)  -> estimation (EKF, Sec. III-E)
      -> control (feedback linearization, eqs. 19-20) -> simulation -> plots / cli

``observability`` (Sec. III) sits beside the loop and needs only ``models``.
"""

__version__ = "0.1.0"
