"""The supervisor's pure core: the continual-improvement test, the decision, the history, the
store and the revert plans. Nothing in this folder imports rclpy or torch
(``tests/unit/test_purity.py`` holds every module here to that); the node layer beside it moves
these objects onto ROS.
"""
