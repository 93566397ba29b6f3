"""station: the experiment station of the obstacle-avoidance HRC study.

Notation used throughout (SI units): ``x`` position of the controlled point in the
task plane [m], ``v`` its velocity [m/s], ``g`` the goal (target centre) [m],
``ID`` Fitts' index of difficulty [bit], ``o`` distance start -> obstacle [m],
``K_l`` the leader coefficient of the robot partner [-].
"""

__version__ = "0.1.0"
