"""Real-robot backends of CC-VLA (no MuJoCo here).

* :mod:`lerobot_ccvla.robots.ur5e` — ``--robot.type=ccvla_ur5e``: a UR5e over ur_rtde running VG-ACC at
  500 Hz (optional extra ``ur``: ``pip install -e ".[ur]"``).
"""
