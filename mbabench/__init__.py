"""mbabench: a benchmark harness for Motion Before Action (MBA) on Adroit, DexArt and MetaWorld.

Data flows one way: suites -> demos -> policies -> train/evaluate -> sweep -> report.
"""

import os

# MuJoCo picks its GL backend when it is first imported; offscreen EGL is the only one that works
# on a headless machine (docs/platform.md#mujoco-rendering-on-cpu). Set it before any suite imports mujoco; users can override.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.2.0"
