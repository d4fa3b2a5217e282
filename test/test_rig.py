"""The rig: one control step's chain (watchdog -> actuator -> plant -> sensor -> bounds), no ROS."""

import math

from uaman_sim.imperfections import Actuator, Sensor
from uaman_sim.plant import Plant
from uaman_sim.rig import Rig
from uaman_sim.safety import StateBounds, Watchdog

X0 = (0.3, math.pi - 0.6, 0.0, 0.0)


def _plant(model):
    return Plant(model, state=X0)


def test_a_bare_rig_steps_the_plant_as_commanded(acrobot):
    """A bare rig steps the plant as commanded."""
    rig, plant = Rig(_plant(acrobot)), _plant(acrobot)
    for u in (0.1, -0.2, 0.3):
        assert rig.step(u) == u
        plant.step(u)
    assert rig.k == 3 and rig.state == plant.state and rig.measured == plant.state


def test_the_chain_runs_in_order(acrobot):
    """Watchdog first (its safe torque enters the actuator), then delay and saturation."""
    actuator = Actuator(delay_steps=1, torque_limit=0.5)
    rig = Rig(_plant(acrobot), actuator=actuator, watchdog=Watchdog(timeout=0.1, safe_torque=2.0))
    assert rig.step(0.3, age=0.0) == 0.0  # the delay line's zero
    assert rig.step(0.4, age=0.5) == 0.3 and rig.event == 'tripped'  # 2.0 enters the line
    assert rig.step(0.4, age=0.0) == 0.5 and rig.saturated and rig.event == 'recovered'
    assert actuator.saturated_steps == 1


def test_the_sensor_reads_every_state_once_and_in_order(acrobot):
    """The sensor reads every state once and in order."""
    plant, reference = _plant(acrobot), _plant(acrobot)
    rig = Rig(plant, sensor=Sensor(0.001, position_noise_std=1e-3, seed=7))
    sensor = Sensor(0.001, position_noise_std=1e-3, seed=7)
    assert rig.measured == sensor.measure(reference.state)
    for u in (0.1, 0.2):
        rig.step(u)
        reference.step(u)
        assert rig.measured == sensor.measure(reference.state)


def test_bounds_say_why_the_state_left_them(acrobot):
    """Bounds say why the state left them."""
    rig = Rig(_plant(acrobot), bounds=StateBounds(position=0.1, velocity=0.0))
    rig.step(0.0)
    assert rig.violation.startswith('|q| > 0.1 rad')
