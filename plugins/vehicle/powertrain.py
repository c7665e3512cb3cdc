"""Engine map, torque converter, automatic gearbox and open differentials.

The driveline is approximated as open differentials everywhere (Chrono's HMMWV 4WD: central, front
and rear all open, Willis ratio −1), which split torque equally: each wheel receives a quarter of the
transmission output torque whatever its speed. The engine speed follows the mean wheel speed through
the overall ratio; below the coupling speed a torque-converter factor (2.0 at stall to 1.0 at
`converter_coupling_rpm`) multiplies the engine torque, and the engine is held at least at idle.
"""

from __future__ import annotations

import numpy as np

from plugins.vehicle.hmmwv import HMMWV, engine_torque

RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)


class Powertrain:
    """Stateful engine + automatic gearbox; `wheel_torque` is called once per physics step."""

    def __init__(self, spec: HMMWV) -> None:
        self.spec = spec
        self.gear = 0
        self.since_shift = 0.0
        self.engine_rpm = spec.idle_rpm

    def reset(self) -> None:
        self.gear = 0
        self.since_shift = 0.0
        self.engine_rpm = self.spec.idle_rpm

    def overall_ratio(self) -> float:
        """Wheel torque per engine torque (before efficiency) in the current gear."""
        return 1.0 / (self.spec.gear_ratios[self.gear] * self.spec.conical_ratio)

    def wheel_torque(self, mean_wheel_speed: float, throttle: float, dt: float) -> float:
        """Drive torque at each of the four wheels (N*m), after shifting if due.

        Args:
            mean_wheel_speed: Mean spin rate of the four wheels (rad/s).
            throttle: Pedal in [0, 1].
            dt: Physics step (s).
        """
        spec = self.spec
        self.since_shift += dt
        coupled = abs(mean_wheel_speed) * self.overall_ratio() * RPM_PER_RAD_S
        if self.since_shift > spec.shift_latency:
            if self.gear < len(spec.gear_ratios) - 1 and coupled > spec.upshift_rpm[self.gear]:
                self.gear += 1
                self.since_shift = 0.0
            elif self.gear > 0 and coupled < spec.downshift_rpm:
                self.gear -= 1
                self.since_shift = 0.0
            coupled = abs(mean_wheel_speed) * self.overall_ratio() * RPM_PER_RAD_S
        self.engine_rpm = max(coupled, spec.idle_rpm)
        converter = spec.converter_stall_ratio - (spec.converter_stall_ratio - 1.0) * min(
            coupled / spec.converter_coupling_rpm, 1.0
        )
        drive = float(engine_torque(spec, self.engine_rpm, throttle)) - float(
            engine_torque(spec, self.engine_rpm, 0.0)
        )
        drag = float(engine_torque(spec, coupled, 0.0)) * min(coupled / spec.idle_rpm, 1.0)
        engine = drive * converter + drag * float(np.sign(mean_wheel_speed))
        return engine * self.overall_ratio() * spec.driveline_efficiency / 4.0
