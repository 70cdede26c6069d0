"""Real rig ingestion: motion-capture exports, DVS ↔ mocap clock sync, LED board calibration.

A lab records its objects the way the paper did: a DVS and a motion-capture system, a sync box
blinking white and IR LEDs before each shot, a 7×5 LED board blinking at 2 Hz for the spatial
calibration. The modules follow that work:

- ``mocap``: VICON / OptiTrack / generic CSV readers, marker tracks, gap filling, resampling;
- ``sync``: blink onsets in the events and in the mocap, clock offset and drift;
- ``calib``: the board, LED centroids from events, intrinsics and DVS ↔ mocap extrinsics;
- ``assemble``: events + mocap + calibration -> a recording folder like the simulator's;
- ``simrig``: the simulator as such a rig (board recordings, shots with sync, VICON CSV).

OpenCV (``pip install 'edge-ttc[rig]'``) is needed for the spatial calibration only.
"""
