"""ecu-dob: stroke-synchronous engine torque control by disturbance observer."""

from ecu import accel as _accel

_accel.install()  # the compiled hot path where its build matches the sources (ecu.accel)
