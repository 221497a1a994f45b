"""The stimulator interface's safety contract, on every registered driver: no public road to a
non-zero intensity (only open/stop/status/close/set_fault_callback and declared safe read-outs),
the spec registry, and the sticky stop on the drivers that can run here without hardware."""
import inspect

import pytest

from alfs.errors import ConfigError, StimulatorStoppedError
from alfs.stim import stimulator as stim_mod
from alfs.stim.sim import SimStimulator
from alfs.stim.stimulator import Setpoint, Stimulator, from_spec, kinds

BASE = {"open", "stop", "status", "close", "set_fault_callback", "limits", "SAFE_PUBLIC", "max_write_s", "hold_s"}


def driver_classes():
    kinds()          # imports every driver module
    seen = set()

    def walk(cls):
        for sub in cls.__subclasses__():
            if sub not in seen and sub.__module__.startswith("alfs.stim."):
                seen.add(sub)
                walk(sub)
    walk(Stimulator)
    return sorted(seen, key=lambda c: c.__qualname__)


def test_registry_knows_the_drivers():
    assert {"sim", "rehastim2"} <= set(kinds())
    assert isinstance(from_spec("sim"), SimStimulator)
    with pytest.raises(ConfigError, match=r"unknown kind 'bogus', expected one of .*'rehastim2'.*'sim'"):
        from_spec("bogus:/dev/x")
    with pytest.raises(ConfigError, match=r"give the serial port"):
        from_spec("rehastim2:")
    with pytest.raises(ConfigError, match=r"takes no options"):
        from_spec("sim:fast")


@pytest.mark.parametrize("cls", driver_classes(), ids=lambda c: c.__qualname__)
def test_no_public_method_can_send_an_intensity(cls):
    public = {n for n, _ in inspect.getmembers(cls) if not n.startswith("_")}
    extra = public - BASE - set(getattr(cls, "SAFE_PUBLIC", ()))
    assert not extra, (f"{cls.__qualname__} has public members {sorted(extra)}: a driver's only road to the "
                       f"device is `_write`, called by the governor; declare read-outs in SAFE_PUBLIC")


def test_sticky_stop_on_the_sim_driver():
    sim = SimStimulator()
    sim.open(40.0, [1, 2])
    sim._write([Setpoint(1, 10.0, 300.0), Setpoint(2, 0.0, 300.0)])
    sim.stop()
    with pytest.raises(StimulatorStoppedError):
        sim._write([Setpoint(1, 10.0, 300.0), Setpoint(2, 0.0, 300.0)])
    sim._write([Setpoint(1, 0.0, 300.0), Setpoint(2, 0.0, 300.0)])     # zeros are always accepted
    sim._reenable(40.0, [1, 2])
    sim._write([Setpoint(1, 10.0, 300.0), Setpoint(2, 0.0, 300.0)])
    assert sim.output_at(float("inf"))[0].current_ma == 10.0


def test_driver_modules_registered_lazily():
    assert "rehastim2" in stim_mod._REGISTRY and "sim" in stim_mod._REGISTRY
