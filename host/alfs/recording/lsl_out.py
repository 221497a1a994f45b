"""Optional LSL outlets of the live session (``--lsl-out``): forces, phase and intensities.

With them, LabRecorder can record the session's decisions with the EMG in one XDF file. They are off by
default: an LSL outlet is visible to every machine LSL discovery reaches (with the default config, the whole
local network), so turning them on logs a warning saying so and naming the config in force.

Samples are stamped with the session's host times (``time.monotonic()``, which is ``pylsl.local_clock()`` on
Linux: tested in tests/emg), so they line up with the EMG's corrected stamps in the XDF file.
"""
from __future__ import annotations

import logging
import os
import socket

import numpy as np

from alfs.errors import ConfigError

log = logging.getLogger(__name__)


class SessionOutlets:
    """Three LSL outlets: ``<prefix>-forces`` (tangential_n, radial_n, moment_nm), ``<prefix>-phase``
    (phase_pct, phase_confidence) and ``<prefix>-intensities`` (governed current per stimulation channel, mA).

    Parameters
    ----------
    enabled : bool
        False (the default): every method does nothing and no outlet exists.
    stim_channels : sequence of int
        Stimulation channels (1-based), one intensity channel each.
    prefix : str
        Stream name prefix.
    source_id : str, optional
        Source id stem (default ``alfs-session-<host>-<pid>``: unique per running session).
    """

    def __init__(self, enabled: bool = False, stim_channels=(), prefix: str = "ALFS", source_id: str | None = None):
        self.enabled = bool(enabled)
        self.stim_channels = tuple(int(c) for c in stim_channels)
        if self.enabled and not self.stim_channels:
            raise ConfigError("LSL outlets: the intensities outlet needs the stimulation channels")
        self.prefix = prefix
        self.source_id = source_id or f"alfs-session-{socket.gethostname()}-{os.getpid()}"
        self._forces = self._phase = self._intensities = None
        self.samples_pushed = {"forces": 0, "phase": 0, "intensities": 0}

    @property
    def names(self) -> tuple:
        return (f"{self.prefix}-forces", f"{self.prefix}-phase", f"{self.prefix}-intensities")

    def open(self) -> "SessionOutlets":
        """Create the outlets (if enabled), with the warning that they are visible on the network."""
        if not self.enabled or self._forces is not None:
            return self
        from alfs.emg.lsl_source import check_lsl_config_file
        check_lsl_config_file()
        import pylsl

        cfg = os.environ.get("LSLAPICFG")
        log.warning("LSL outlets %s are on: every machine LSL discovery reaches can see and record them (%s)",
                    ", ".join(self.names), f"LSLAPICFG={cfg}" if cfg else
                    "no LSLAPICFG: liblsl's default config, the local network")

        def outlet(name, kind, labels, units):
            info = pylsl.StreamInfo(name, kind, len(labels), pylsl.IRREGULAR_RATE, pylsl.cf_double64,
                                    f"{self.source_id}-{name}")
            info.set_channel_labels(list(labels))
            info.set_channel_units(list(units))
            info.desc().append_child("acquisition").append_child_value("manufacturer", "alfs live session")
            return pylsl.StreamOutlet(info)

        self._forces = outlet(self.names[0], "Force", ("tangential_n", "radial_n", "moment_nm"),
                              ("newtons", "newtons", "newton-metres"))
        self._phase = outlet(self.names[1], "Phase", ("phase_pct", "phase_confidence"), ("percent", "1"))
        self._intensities = outlet(self.names[2], "Stimulation",
                                   tuple(f"channel_{c}_ma" for c in self.stim_channels),
                                   ("milliamperes",) * len(self.stim_channels))
        return self

    def close(self) -> None:
        self._forces = self._phase = self._intensities = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def forces(self, t_host_s: float, tangential_n: float, radial_n: float, moment_nm: float) -> None:
        if self._forces is not None:
            self._forces.push_sample([tangential_n, radial_n, moment_nm], t_host_s)
            self.samples_pushed["forces"] += 1

    def phase(self, t_host_s: float, phase_pct: float, phase_confidence: float) -> None:
        if self._phase is not None:
            self._phase.push_sample([phase_pct, phase_confidence], t_host_s)
            self.samples_pushed["phase"] += 1

    def intensities(self, t_host_s: float, governed_ma) -> None:
        if self._intensities is not None:
            v = np.asarray(governed_ma, dtype=float).ravel()
            if v.size != len(self.stim_channels):
                raise ConfigError(f"LSL outlets: {v.size} intensities for {len(self.stim_channels)} channels")
            self._intensities.push_sample(v.tolist(), t_host_s)
            self.samples_pushed["intensities"] += 1
