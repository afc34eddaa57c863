"""alohakit: ALOHA and ACT without ROS.

The simulated ALOHA (two ViperX arms in MuJoCo), ACT-format demonstration data, the ACT
policy, and the real-robot stack on Dynamixel motors, behind one CLI: ``alohakit <verb>``.
"""

__version__ = "0.1.0"
