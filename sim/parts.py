"""The truth's decomposition of every motor torque, named once.

``motor torque = inertial + coriolis + gravity + friction + deadzone + saturation`` (N m, per
joint): the simulator computes each part (:mod:`racer5.sim.simulate`), the log stores each as
``truth/tau_PART`` (:mod:`racer5.acquisition.schema`), and a physics model is held to the first
four (:data:`MODEL_PARTS`: the drive's deadzone and saturation are no model's to predict). A log
with the elastic drive (:mod:`racer5.sim.drive`) has two parts more, ``truth/tau_elastic`` and
``truth/tau_ripple`` (optional channels: ``racer5.acquisition.log.DRIVE_PARTS``).
"""

RIGID_BODY_PARTS: tuple[str, ...] = ("inertial", "coriolis", "gravity")
MODEL_PARTS: tuple[str, ...] = (*RIGID_BODY_PARTS, "friction")  # what a physics model decomposes
DRIVE_PARTS: tuple[str, ...] = ("deadzone", "saturation")
TRUTH_PARTS: tuple[str, ...] = tuple(f"tau_{p}" for p in (*MODEL_PARTS, *DRIVE_PARTS))  # the log's truth/ names
