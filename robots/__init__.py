"""Robot and gripper models (URDF data with provenance), kinematics, and a
UR controller emulator (``robots.ursim``)."""
