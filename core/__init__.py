"""Below ``server`` and ``lab``, above ``brain`` and ``hardware``: what the daemon and the lab share.

- ``core.checkpoint``: the brain's file format.
- ``core.iteration``: the robot's half of one learning iteration (thesis section 3.2.6).
"""
