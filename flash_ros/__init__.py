"""flash_ros: Flash motion prediction (Bayesian inverse planning + learned motion profiles).

The core (``roadmap``, ``goals``, ``features``, ``experts``, ``trajectory``, ``inference``,
``predictor``) is free of ROS; ``codec``, ``bag`` and ``node`` adapt it to ROS 2 messages.
"""

__version__ = '0.1.0'
