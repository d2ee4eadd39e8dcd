"""The MuJoCo plant's options, checked in one place (issue 32): the scenarios' ``[plant]`` table and
:func:`qpctrl.plants.mujoco.mujoco_model` check their values with these objects.

Kept apart from :mod:`qpctrl.plants.mujoco` so that reading a scenario does not import MuJoCo.
"""

from __future__ import annotations

from qpctrl.checks import Choice, Range

#: "ideal": the controller's own model steps (q integrated, or 000 §4's dynamics simulated);
#: "mujoco": a MuJoCo simulation of the same robot and object is the plant
ENGINES = Choice(("ideal", "mujoco"))
#: how the hands hold the object: welds, or pads pressing on its faces with friction
GRASPS = Choice(("weld", "contact"))
#: where the two welds go (qpctrl.plants.mujoco's docstring)
WELDS = Choice(("loop", "object"))
#: the servos a kinematic controller drives (a dynamic scenario's law drives motors)
SERVOS = Choice(("position", "velocity"))
#: what the position servos are sent: the measured q advanced by the controller's step
#: ("measured") or the last set-point advanced by it ("integrated"; scenarios.plant's docstring)
COMMANDS = Choice(("measured", "integrated"))
#: the control rate (Hz); 0: 1 / controller.dt
RATE = Range(0.0, 20_000.0, unit="Hz", meaning="0 for 1 / controller.dt, else the control rate")
#: MuJoCo steps per control period; 0: the fewest that keep MuJoCo's step ≤ MAX_TIMESTEP
SUBSTEPS = Range(0, 10_000, integer=True,
                 meaning="MuJoCo steps per control period; 0 for steps of at most 0.5 ms")  # fmt: skip
#: the largest MuJoCo step the default substeps give (s): a tenth of the welds' 5 ms time constant
MAX_TIMESTEP = 0.0005
#: the plant's object mass (kg); negative: the controller's (a dynamic scenario's
#: dynamics.object_mass, else 0.1 kg)
PLANT_MASS = Range(
    -1.0, 1e4, unit="kg", meaning="the plant's object; negative for the controller's"
)
#: a servo gain; 0: the default (qpctrl.plants.mujoco.servo_gains)
SERVO_GAIN = Range(0.0, 1e7, meaning="0 for the default per joint, else one gain for every joint")
#: the pads' sliding friction coefficient μ
FRICTION = Range(0.0, 10.0, low_open=True, meaning="the pads' sliding friction coefficient μ")
#: how far each pad is set into the object's face at the grasp (m)
SQUEEZE = Range(0.0, 0.05, unit="m", meaning="each pad's preload into the object's face")
#: the MuJoCo run's own checks: the object's tracking, the hands' closure
TRACKING = Range(
    0.0, 10.0, low_open=True, unit="m", meaning="the object's final distance from its target"
)
CLOSURE = Range(0.0, 10.0, low_open=True, unit="m", meaning="the hands' largest gap")
CLOSURE_ANGLE = Range(0.0, 3.2, low_open=True, unit="rad", meaning="the hands' largest angle")
#: a passive joint's armature in MuJoCo (kg·m², or kg for a prismatic joint)
ARMATURE = Range(0.0, 1.0, unit="kg·m²", meaning="a passive joint's armature in the plant")
