"""The exponential filterbank: events -> uint8 (C, H, W) tensors, the network's input.

Per pixel and polarity, filters y[n] = α·y[n-1] + (1-α)·x[n] on 200 µs steps (docs/design.md §6),
read out every 1 ms (dart) / 3 ms (ball), downscaled (the profiles: 4x4 sensor pixels per cell)
and centre-cropped, quantised to uint8.
One numba kernel (``kernel``) serves both paths:

    FilterBank(profile)           streaming: ingest(events) in any chunks, readouts at boundaries
    render(events, profile)       offline: (t_us[N], x[N, C, H, W]) for a whole recording

Both make byte-identical tensors for the same events. Parameters come from the profile's
``[filterbank]`` section (``edge_ttc.profiles``).
"""

from edge_ttc.filterbank.quantise import chw_to_patch4, patch4_to_chw, quantise
from edge_ttc.filterbank.render import readout_times, render
from edge_ttc.filterbank.stream import LAYOUTS, FilterBank

__all__ = [
    "LAYOUTS",
    "FilterBank",
    "chw_to_patch4",
    "patch4_to_chw",
    "quantise",
    "readout_times",
    "render",
]
