"""The robot's vocabulary, shared by every package of the project: joint names and
order, the sensor and command dataclasses, units and frames (`robot.types`), the
kinematic model (`robot/hubo.xml`, `robot.kinematics`), the one typed configuration
loader (`robot.config`) and its command-line counterpart (`robot.options`), and the
multicast socket confinement of every transport (`robot.multicast`).

Import rule (tests/test_import_rules.py): `robot` imports nothing else of the project.
"""
import os

MODEL_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "hubo.xml")
