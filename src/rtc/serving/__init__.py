"""Remote inference: ``rtc serve`` (server) and ``RemotePolicy`` (client), openpi-wire-compatible.

The client side imports only NumPy, msgpack and websockets, so a robot computer stays light."""

from rtc.serving.client import CallTiming, RemoteDropped, RemotePolicy, RemoteTimeout, timing_table

__all__ = ["CallTiming", "RemoteDropped", "RemotePolicy", "RemoteTimeout", "timing_table"]
