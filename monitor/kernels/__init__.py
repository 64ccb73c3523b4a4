"""Dr.Jit kernels of the metric: device layout and replay, image preparation, the distance launches.

- :mod:`.device`: moving arrays to the device, replaying recorded launches;
- :mod:`.prepare`: an image (or accumulation) laid out on the device, and a pair joined;
- :mod:`.launches`: dist(p) at any set of centre pixels (Section V-B).
"""

from .device import sync, to_device
from .launches import LAYOUTS, MEDIAN_MAX_FOCUS, dist
from .prepare import INVALID_ID, DeviceField, DeviceImage, pair, prepare_image

__all__ = ["INVALID_ID", "LAYOUTS", "MEDIAN_MAX_FOCUS", "DeviceField", "DeviceImage", "dist", "pair",
           "prepare_image", "sync", "to_device"]
