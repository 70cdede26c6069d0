"""edge-ttc: time to collision and impact point from a Dynamic Vision Sensor.

Pipeline (docs/design.md §2): decode -> filterbank -> CNN (onnxruntime) -> Bayesian smoother ->
alert policy -> serial frame. Heavy modules are imported by the stage that needs them, so
``import edge_ttc`` stays cheap for the CLI.
"""

__version__ = "0.1.0"
