"""SEA bench: HIL test bench for RES-CLF QP torque control of series elastic actuators over CAN."""

__version__ = "0.1.0"
